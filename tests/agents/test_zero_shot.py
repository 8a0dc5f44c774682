import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from vgmr.agents.zero_shot import Unavailable, ZeroShotAgent, first_action
from vgmr.config import ZeroShotConfig


@pytest.fixture
def endpoint():
    """A local OpenAI-compatible server that answers with a queued reply and keeps the requests."""
    requests, replies = [], []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self):
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            requests.append({"path": self.path, "auth": self.headers.get("Authorization"), "body": body})
            payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": replies.pop(0)}}]})
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.end_headers()
            self.wfile.write(payload.encode())

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_port}/v1", requests, replies
    server.shutdown()


OBS = {"image": np.zeros((8, 8, 3), np.uint8), "goal_image": np.ones((8, 8, 3), np.uint8), "colors": ["red", "blue"]}


def test_the_client_sends_both_images_and_parses_the_reply(endpoint, monkeypatch):
    url, requests, replies = endpoint
    monkeypatch.setenv("TEST_KEY", "secret")
    agent = ZeroShotAgent(ZeroShotConfig(base_url=url, model="some-vlm", api_key_env="TEST_KEY"))
    replies.append("I would Pick Up RED first.")
    action, info = agent.act(OBS, ["insert blue"])
    assert action == "pick up red" and "fallback" not in info
    sent = requests[0]
    assert sent["path"] == "/v1/chat/completions" and sent["auth"] == "Bearer secret"
    assert sent["body"]["model"] == "some-vlm"
    content = sent["body"]["messages"][1]["content"]
    assert [c["type"] for c in content] == ["text", "image_url", "image_url"]
    assert all(c["image_url"]["url"].startswith("data:image/png;base64,") for c in content[1:])
    assert "insert blue" in content[0]["text"]


def test_a_reply_without_an_action_is_recorded_not_raised(endpoint):
    url, _, replies = endpoint
    agent = ZeroShotAgent(ZeroShotConfig(base_url=url, model="m"))
    replies.append("I am not sure.")
    action, info = agent.act(OBS, [])
    assert action == "I am not sure." and "fallback" in info


def test_unconfigured_is_unavailable(monkeypatch):
    monkeypatch.delenv("VGMR_ZERO_SHOT_URL", raising=False)
    with pytest.raises(Unavailable, match="VGMR_ZERO_SHOT_URL"):
        ZeroShotAgent(ZeroShotConfig())


def test_first_action_ignores_unknown_colours():
    assert first_action("insert green, then insert red", ["red"]) == "insert red"
    assert first_action("nothing", ["red"]) is None
