"""The slice of the OpenAI chat-completions API that pointing speaks: one user message holding
an image (as a base64 data URL) and a text prompt, answered by one assistant message.

vLLM, SGLang and `v2f serve pointer` all accept this request, so the HTTP backend talks to any
of them and the server answers any client written for them.
"""

from __future__ import annotations

import base64
import binascii
import time
import uuid
from dataclasses import dataclass

import cv2
import numpy as np

from pointing.errors import PointingError


class ChatRequestError(PointingError):
    """A chat-completions request that pointing cannot answer (malformed, no image, no text)."""


def image_data_url(image: np.ndarray) -> str:
    """(H, W, 3) uint8 RGB as a PNG data URL."""
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
    if not ok:
        raise PointingError("the image could not be encoded as PNG")
    return "data:image/png;base64," + base64.b64encode(encoded.tobytes()).decode()


def decode_data_url(url: str) -> np.ndarray:
    """A base64 image data URL (PNG, JPEG, ...) as (H, W, 3) uint8 RGB."""
    if not url.startswith("data:image/") or ";base64," not in url:
        raise ChatRequestError(
            "image_url must be a base64 data URL (data:image/png;base64,...); this server fetches nothing"
        )
    try:
        data = base64.b64decode(url.split(";base64,", 1)[1], validate=True)
    except (binascii.Error, ValueError) as error:
        raise ChatRequestError(f"image_url holds invalid base64 ({error})") from error
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ChatRequestError("image_url does not hold a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def chat_request(model: str, image: np.ndarray, prompt: str, max_tokens: int = 256) -> dict:
    return {
        "model": model,
        "messages": [
            {
                "role": "user",
                "content": [
                    {"type": "image_url", "image_url": {"url": image_data_url(image)}},
                    {"type": "text", "text": prompt},
                ],
            }
        ],
        "max_tokens": max_tokens,
        "temperature": 0.0,
    }


@dataclass(frozen=True, eq=False)
class ChatQuery:
    model: str
    image: np.ndarray  # (H, W, 3) uint8 RGB
    prompt: str


def parse_chat_request(payload: object) -> ChatQuery:
    """The image and prompt of the last user message; every shape error is a ChatRequestError."""
    if not isinstance(payload, dict):
        raise ChatRequestError("the request body must be a JSON object")
    messages = payload.get("messages")
    if not isinstance(messages, list) or not messages:
        raise ChatRequestError("'messages' must be a non-empty list")
    users = [m for m in messages if isinstance(m, dict) and m.get("role") == "user"]
    if not users:
        raise ChatRequestError("no message with role 'user'")
    content = users[-1].get("content")
    if not isinstance(content, list):
        raise ChatRequestError("the user message's content must be a list of parts with an image_url and a text")
    images, texts = [], []
    for part in content:
        if not isinstance(part, dict):
            raise ChatRequestError("every content part must be an object with a 'type'")
        if part.get("type") == "image_url":
            image_url = part.get("image_url")
            url = image_url.get("url") if isinstance(image_url, dict) else image_url
            if not isinstance(url, str):
                raise ChatRequestError("an image_url part needs image_url.url")
            images.append(url)
        elif part.get("type") == "text":
            if not isinstance(part.get("text"), str):
                raise ChatRequestError("a text part needs a string 'text'")
            texts.append(part["text"])
        else:
            raise ChatRequestError(f"unsupported content part type {part.get('type')!r}; use image_url and text")
    if len(images) != 1:
        raise ChatRequestError(f"the user message must hold exactly one image, it holds {len(images)}")
    prompt = " ".join(t.strip() for t in texts if t.strip())
    if not prompt:
        raise ChatRequestError("the user message holds no text: say what to point at")
    return ChatQuery(model=str(payload.get("model", "")), image=decode_data_url(images[0]), prompt=prompt)


def chat_response(model: str, answer: str) -> dict:
    return {
        "id": f"chatcmpl-{uuid.uuid4().hex[:24]}",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [{"index": 0, "message": {"role": "assistant", "content": answer}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 0, "completion_tokens": 0, "total_tokens": 0},
    }


def answer_text(response: object) -> str:
    """The assistant's text in a chat-completions response."""
    try:
        content = response["choices"][0]["message"]["content"]  # type: ignore[index]
    except (KeyError, IndexError, TypeError) as error:
        raise PointingError(f"not a chat-completions response ({type(error).__name__}: {error})") from error
    if isinstance(content, list):  # some servers answer in typed parts
        content = "".join(part.get("text", "") for part in content if isinstance(part, dict))
    if not isinstance(content, str):
        raise PointingError("the chat-completions response holds no text answer")
    return content
