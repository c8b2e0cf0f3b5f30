"""OpenAI-compatible chat completions (OpenAI, vLLM, Ollama, LM Studio, llama.cpp server, ...).

Through the official ``openai`` SDK with its retries off (ours apply, see ``propose.retry``). The
map image goes inline as a ``data:image/png;base64`` URL; the answer format is requested as a
``json_schema`` response format, and plain JSON-in-text is used once the server answers 400 to it.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlparse

from ...errors import require
from ..parse import ANSWER_SCHEMA
from ..vlm import Call, RawAnswer, VLMProposer


class SdkProposer(VLMProposer):
    """A backend over a vendor SDK of the ``openai`` package's shape, which ``anthropic`` shares
    (one generator writes both): a client class taking ``base_url``, ``api_key``, ``timeout`` and
    ``max_retries``, and the exception classes ``APITimeoutError``, ``APIConnectionError`` and
    ``APIResponseValidationError``. A subclass names the SDK and its client class."""

    sdk_module = ""  # the package to import, e.g. "openai"
    client_class = ""  # its client class, e.g. "OpenAI"

    def _sdk(self) -> Any:
        return require(self.sdk_module, "vlm", f"the {self.provider}:MODEL backend")

    def _create_client(self) -> Any:
        return getattr(self._sdk(), self.client_class)(
            base_url=self.base_url,
            api_key=self._api_key(),
            timeout=self.timeout_s,
            max_retries=0,  # our own retries (propose.retry) see every attempt
        )

    def _timeout_types(self) -> tuple[type[BaseException], ...]:
        return (self._sdk().APITimeoutError, TimeoutError)

    def _connection_types(self) -> tuple[type[BaseException], ...]:
        return (self._sdk().APIConnectionError, ConnectionError)

    def _invalid_types(self) -> tuple[type[BaseException], ...]:
        return (self._sdk().APIResponseValidationError, ValueError)


class OpenAICompatProposer(SdkProposer):
    """``openai:MODEL``; see :class:`~trace_forecast.propose.vlm.VLMProposer` for the arguments."""

    provider = "openai"
    default_key_env = "OPENAI_API_KEY"
    sdk_module = "openai"
    client_class = "OpenAI"

    def _hosted(self) -> bool:
        return self.base_url is None or urlparse(self.base_url).hostname == "api.openai.com"

    def _complete(self, call: Call, use_schema: bool) -> RawAnswer:
        content: list[dict[str, Any]] = [{"type": "text", "text": call.user}]
        if call.png is not None:
            url = "data:image/png;base64," + self._b64(call.png)
            content.append({"type": "image_url", "image_url": {"url": url}})
        kwargs: dict[str, Any] = {
            "model": self.model,
            "messages": [
                {"role": "system", "content": call.system},
                {"role": "user", "content": content},
            ],
            "seed": call.seed,
        }
        # The hosted API wants max_completion_tokens (reasoning models reject max_tokens);
        # self-hosted servers mostly know only max_tokens.
        kwargs["max_completion_tokens" if self._hosted() else "max_tokens"] = call.max_output_tokens
        if self.temperature is not None:
            kwargs["temperature"] = self.temperature
        if use_schema:
            kwargs["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "trajectories", "schema": ANSWER_SCHEMA, "strict": True},
            }
        resp = self.client.chat.completions.create(**kwargs)
        text = resp.choices[0].message.content if resp.choices else ""
        u = getattr(resp, "usage", None)
        return RawAnswer(
            text=text or "",
            input_tokens=int(getattr(u, "prompt_tokens", 0) or 0),
            output_tokens=int(getattr(u, "completion_tokens", 0) or 0),
        )
