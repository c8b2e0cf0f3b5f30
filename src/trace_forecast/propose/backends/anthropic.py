"""Anthropic messages API through the ``anthropic`` SDK (retries off; ours apply).

The map image is a base64 ``image`` source block; the answer format is a forced tool call whose
input schema is the answer schema (the tool input is the answer). If the server answers 400 to
tools (some proxies), the JSON instructions in the prompt are used and the text is parsed. The
SDK's messages API takes no temperature here, so ``temperature`` only enters the cache key.
"""

from __future__ import annotations

import json
from typing import Any

from ..parse import ANSWER_SCHEMA
from ..vlm import Call, RawAnswer
from .openai_compat import SdkProposer

TOOL_NAME = "submit_trajectories"


class AnthropicProposer(SdkProposer):
    """``anthropic:MODEL``; see :class:`~trace_forecast.propose.vlm.VLMProposer` for the arguments."""

    provider = "anthropic"
    default_key_env = "ANTHROPIC_API_KEY"
    sdk_module = "anthropic"
    client_class = "Anthropic"

    def _complete(self, call: Call, use_schema: bool) -> RawAnswer:
        content: list[dict[str, Any]] = []
        if call.png is not None:
            content.append(
                {
                    "type": "image",
                    "source": {
                        "type": "base64",
                        "media_type": "image/png",
                        "data": self._b64(call.png),
                    },
                }
            )
        content.append({"type": "text", "text": call.user})
        kwargs: dict[str, Any] = {
            "model": self.model,
            "max_tokens": call.max_output_tokens,
            "system": call.system,
            "messages": [{"role": "user", "content": content}],
        }
        if use_schema:
            kwargs["tools"] = [
                {
                    "name": TOOL_NAME,
                    "description": "Submit the rationale and the predicted trajectories.",
                    "input_schema": ANSWER_SCHEMA,
                }
            ]
            kwargs["tool_choice"] = {"type": "tool", "name": TOOL_NAME}
        resp = self.client.messages.create(**kwargs)
        texts = []
        for block in resp.content or []:
            if getattr(block, "type", "") == "tool_use":
                return RawAnswer(json.dumps(block.input), *_tokens(resp))
            if getattr(block, "type", "") == "text":
                texts.append(block.text)
        return RawAnswer("\n".join(texts), *_tokens(resp))


def _tokens(resp: Any) -> tuple[int, int]:
    u = getattr(resp, "usage", None)
    return int(getattr(u, "input_tokens", 0) or 0), int(getattr(u, "output_tokens", 0) or 0)
