"""Can the default vision tower (CLIP 2x128, patch 16, 96 px) learn stacking order and blockers
from dense per-colour labels? Train tower + head on renders, test on held-out boards.

    python experiments/vision_tower/train_head.py flat|attention MINUTES [TRAIN.npz]   (held-out: /tmp/vp/heldout.npz)

`flat`: MLPs on the flattened patch tokens; `attention`: per-colour queries that cross-attend to
both images' tokens (saved to /tmp/vp/tower_attn).
"""

import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from transformers import CLIPVisionConfig, CLIPVisionModel

torch.manual_seed(0)
torch.set_num_threads(2)
head_kind, minutes = sys.argv[1], float(sys.argv[2])
if head_kind not in ("flat", "attention"):
    sys.exit(f"head {head_kind!r}; allowed: flat, attention")
tr, te = dict(np.load(sys.argv[3] if len(sys.argv) > 3 else "/tmp/vp/train.npz")), dict(np.load("/tmp/vp/heldout.npz"))
MEAN = torch.tensor([0.4815, 0.4578, 0.4082]).view(1, 3, 1, 1)
STD = torch.tensor([0.2686, 0.2613, 0.2758]).view(1, 3, 1, 1)


def px(a):
    return (torch.from_numpy(a).permute(0, 3, 1, 2).float() / 255 - MEAN) / STD


cfg = CLIPVisionConfig(
    hidden_size=128,
    intermediate_size=512,
    num_hidden_layers=2,
    num_attention_heads=4,
    image_size=96,
    patch_size=16,
    projection_dim=128,
)
tower = CLIPVisionModel(cfg)


class FlatHead(nn.Module):
    """MLPs on the flattened patch tokens: ancestors from the goal, places and blockers from both"""

    def __init__(self):
        super().__init__()
        D = 36 * 128
        self.goal = nn.Sequential(nn.Linear(D, 256), nn.GELU(), nn.Linear(256, 100))
        self.joint = nn.Sequential(nn.Linear(2 * D, 256), nn.GELU(), nn.Linear(256, 60))

    def forward(self, g, c):
        g, c = g.flatten(1), c.flatten(1)  # (B, 36*128)
        j = self.joint(torch.cat([g, c], 1))
        return self.goal(g).view(-1, 10, 10), j[:, :50].view(-1, 10, 5), j[:, 50:]


class AttentionHead(nn.Module):
    """colour queries cross-attend to both images' patch tokens"""

    def __init__(self):
        super().__init__()
        self.q = nn.Parameter(torch.randn(10, 128) * 0.02)
        self.src = nn.Parameter(torch.randn(2, 128) * 0.02)  # which image a token came from
        self.attn = nn.MultiheadAttention(128, 4, batch_first=True)
        self.attn2 = nn.MultiheadAttention(128, 4, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(128, 256), nn.GELU(), nn.Linear(256, 128))
        self.pair = nn.Sequential(nn.Linear(256, 256), nn.GELU(), nn.Linear(256, 1))
        self.place = nn.Linear(128, 6)

    def forward(self, g, c):
        tokens = torch.cat([g + self.src[0], c + self.src[1]], 1)
        q = self.q.expand(len(g), -1, -1)
        h = q + self.attn(q, tokens, tokens)[0]
        h = h + self.attn2(h, tokens, tokens)[0]
        h = h + self.mlp(h)  # (B, 10, 128)
        pair = self.pair(
            torch.cat([h[:, :, None].expand(-1, -1, 10, -1), h[:, None].expand(-1, 10, -1, -1)], -1)
        ).squeeze(-1)
        p = self.place(h)
        return pair, p[..., :5], p[..., 5]


head = FlatHead() if head_kind == "flat" else AttentionHead()
opt = torch.optim.AdamW([*tower.parameters(), *head.parameters()], lr=1e-3, weight_decay=0.01)


def feats(x):
    return tower(pixel_values=x).last_hidden_state[:, 1:]  # (B, 36, 128)


def forward(b):
    return head(feats(px(b["goal"])), feats(px(b["image"])))


def losses(b, out):
    anc, place, block = out
    A, M = torch.from_numpy(b["anc"][:, 0]), torch.from_numpy(b["anc"][:, 1])
    la = (F.binary_cross_entropy_with_logits(anc, A, reduction="none") * M).sum() / M.sum()
    lp = F.cross_entropy(place.reshape(-1, 5), torch.from_numpy(b["place"]).reshape(-1))
    B = torch.from_numpy(b["block"])
    m = B >= 0
    lb = F.binary_cross_entropy_with_logits(block[m], B[m])
    return la, lp, lb


def evaluate():
    tower.eval()
    head.eval()
    r = dict(anc=[0, 0], place=[0, 0], block_pos=[0, 0], block_neg=[0, 0], state_exact=[0, 0])
    with torch.no_grad():
        for i in range(0, len(te["goal"]), 128):
            b = {k: v[i : i + 128] for k, v in te.items()}
            anc, place, block = forward(b)
            A, M = b["anc"][:, 0], b["anc"][:, 1] > 0
            # only pairs with a dependency either way (the ones that decide the order)
            dep = M & ((A + A.transpose(0, 2, 1)) > 0)
            r["anc"][0] += ((anc.numpy() > 0) == (A > 0))[dep].sum()
            r["anc"][1] += dep.sum()
            P = b["place"]
            pres = P > 0
            r["place"][0] += (place.argmax(-1).numpy() == P)[pres].sum()
            r["place"][1] += pres.sum()
            B = b["block"]
            pred = block.numpy() > 0
            r["block_pos"][0] += (pred & (B == 1)).sum()
            r["block_pos"][1] += (B == 1).sum()
            r["block_neg"][0] += (~pred & (B == 0)).sum()
            r["block_neg"][1] += (B == 0).sum()
            ok = ((place.argmax(-1).numpy() == P) | ~pres).all(1) & ((pred == (B == 1)) | (B < 0)).all(1)
            r["state_exact"][0] += ok.sum()
            r["state_exact"][1] += len(ok)
    tower.train()
    head.train()
    return {k: round(a / max(n, 1), 3) for k, (a, n) in r.items()}


n = len(tr["goal"])
print("train", n, "test", len(te["goal"]), flush=True)
t0 = time.time()
step = 0
rng = np.random.default_rng(0)
while time.time() - t0 < minutes * 60:
    for idx in np.array_split(rng.permutation(n), n // 64):
        b = {k: v[idx] for k, v in tr.items()}
        la, lp, lb = losses(b, forward(b))
        opt.zero_grad()
        (la + lp + lb).backward()
        opt.step()
        step += 1
        if step % 100 == 0:
            print(
                step,
                round(time.time() - t0),
                "loss anc %.3f place %.3f block %.3f" % (la.item(), lp.item(), lb.item()),
                flush=True,
            )
        if step % 500 == 0:
            print("eval", evaluate(), flush=True)
        if time.time() - t0 > minutes * 60:
            break
print("final", step, "steps", evaluate(), flush=True)
if head_kind == "attention":
    tower.save_pretrained("/tmp/vp/tower_attn")
    print("saved", flush=True)
