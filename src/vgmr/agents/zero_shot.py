"""Zero-shot baseline: a chat model over any OpenAI-compatible endpoint, shown the two images.

Unavailable (a clear error) unless an endpoint and a model are configured. The
reply's first well-formed action is executed; a reply without one is executed
as it is, which the env counts as an invalid action, and `info` records it.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import urllib.error
import urllib.request
from typing import Any

import numpy as np
from PIL import Image

from vgmr.config import ZeroShotConfig
from vgmr.env import VERBS, ActionParseError, parse_action

SYSTEM = (
    "You assemble an interlocking puzzle board from images. The first image shows the goal "
    "(the assembled board), the second the current scene: the board, pieces on the table, "
    "and the gripper on the right with the piece it holds. A piece can go in only after every "
    "piece below it; a piece left inserted above a missing one blocks it and must be taken out. "
    "Lying pieces must be reoriented (while held) before insertion. Answer with exactly one "
    "action: 'pick up C', 'put down C', 'reorient C' or 'insert C', C a colour from the list."
)


class Unavailable(RuntimeError):
    """The method cannot run here; the message says what to configure."""


def _data_url(image: np.ndarray) -> str:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def first_action(text: str, colors: list[str]) -> str | None:
    """The first 'verb colour' in a free-form reply, or None."""
    words = re.sub(r"[^a-z ]", " ", text.lower()).split()
    for i in range(len(words)):
        for verb in VERBS:
            n = len(verb.split())
            candidate = " ".join(words[i:i + n + 1])
            try:
                return str(parse_action(candidate, colors))
            except ActionParseError:
                continue
    return None


class ZeroShotAgent:
    def __init__(self, config: ZeroShotConfig):
        self.base_url = (config.base_url or os.environ.get("VGMR_ZERO_SHOT_URL", "")).rstrip("/")
        self.model = config.model or os.environ.get("VGMR_ZERO_SHOT_MODEL", "")
        if not self.base_url or not self.model:
            raise Unavailable("zero_shot is unavailable: set zero_shot.base_url and zero_shot.model "
                              "(or VGMR_ZERO_SHOT_URL and VGMR_ZERO_SHOT_MODEL) to an OpenAI-compatible endpoint")
        self.api_key = os.environ.get(config.api_key_env, "")
        self.timeout = config.timeout_s

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        colors = list(obs["colors"])
        text = (f"Pieces: {', '.join(colors)}. Actions so far: {', '.join(history[-8:]) or 'none'}. "
                "What is the next action?")
        content = [{"type": "text", "text": text},
                   {"type": "image_url", "image_url": {"url": _data_url(obs["goal_image"])}},
                   {"type": "image_url", "image_url": {"url": _data_url(obs["image"])}}]
        reply = self._chat([{"role": "system", "content": SYSTEM}, {"role": "user", "content": content}])
        action = first_action(reply, colors)
        info: dict[str, Any] = {"reflected": False, "reply": reply}
        if action is None:
            info["fallback"] = "no well-formed action in the reply; executed as it is (invalid)"
            action = reply.strip()
        info.update(proposed=action, final=action)
        return action, info

    def _chat(self, messages: list[dict]) -> str:
        body = json.dumps({"model": self.model, "messages": messages, "temperature": 0}).encode()
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        request = urllib.request.Request(f"{self.base_url}/chat/completions", body, headers)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as response:
                payload = json.loads(response.read())
        except (urllib.error.URLError, TimeoutError) as error:
            raise RuntimeError(f"zero-shot endpoint {self.base_url} failed: {error}") from error
        try:
            return payload["choices"][0]["message"]["content"] or ""
        except (KeyError, IndexError, TypeError):
            raise RuntimeError(f"zero-shot endpoint {self.base_url} sent no choices[0].message.content: "
                               f"{str(payload)[:200]}") from None
