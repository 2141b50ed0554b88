"""A pointer that asks an OpenAI-compatible chat-completions server: vLLM serving Embodied-R1 (or
any pointing VLM), or `v2f serve pointer`.

It sends the answer format's prompt with the image as a data URL and parses the reply in that
format, so the pixels come back in the original image whatever the model saw.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import numpy as np

from pointing.chat_api import answer_text, chat_request
from pointing.errors import BackendError
from pointing.formats import EmbodiedR1Format, get_format
from pointing.records import Pixel


class HttpPointer:
    def __init__(
        self,
        url: str,
        model: str = "pointer",
        answer_format: str = "embodied-r1",
        timeout_s: float = 60.0,
        api_key: str | None = None,
        reasoning: bool = False,
    ) -> None:
        self.endpoint = url.rstrip("/") + "/chat/completions"
        self.model = model
        self.format = get_format(answer_format)
        self.timeout_s = timeout_s
        self.api_key = api_key
        self.reasoning = reasoning
        self.last_answer = ""

    def prompt(self, instruction: str) -> str:
        if isinstance(self.format, EmbodiedR1Format):
            return self.format.prompt(instruction, reasoning=self.reasoning)
        return self.format.prompt(instruction)

    def point(self, image: np.ndarray, instruction: str) -> list[Pixel]:
        body = json.dumps(chat_request(self.model, image, self.prompt(instruction))).encode()
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        request = urllib.request.Request(self.endpoint, data=body, headers=headers, method="POST")
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as reply:
                response = json.loads(reply.read())
        except urllib.error.HTTPError as error:
            raise BackendError(f"{self.endpoint} answered HTTP {error.code}: {_server_message(error)}") from error
        except (urllib.error.URLError, TimeoutError, ConnectionError) as error:
            reason = getattr(error, "reason", error)
            raise BackendError(f"cannot reach {self.endpoint} ({reason}); is the server running?") from error
        except json.JSONDecodeError as error:
            raise BackendError(f"{self.endpoint} did not answer JSON ({error})") from error
        self.last_answer = answer_text(response)
        height, width = image.shape[:2]
        return self.format.parse(self.last_answer, width, height)


def _server_message(error: urllib.error.HTTPError) -> str:
    try:
        payload = json.loads(error.read())
        return str(payload["error"]["message"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        return error.reason or "no details"
