"""A client for OpenAI-compatible chat-completions servers (vLLM, SGLang, Ollama, DashScope's
compatible mode, ...), with images, retries and an on-disk answer cache.

Configuration, each an argument or else an environment variable:

- base URL: ``KEYPOSE_VLM_BASE_URL``, e.g. ``http://localhost:8000/v1``; ``/chat/completions`` is
  appended unless the URL already ends with it;
- model: ``KEYPOSE_VLM_MODEL``, default :data:`DEFAULT_MODEL`;
- API key: read only from the environment variable named by ``api_key_env`` (default
  ``KEYPOSE_VLM_API_KEY``), never from a file; without one no ``Authorization`` header is sent,
  which is what local servers expect.

Only the standard library is used for HTTP (``urllib``).
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import socket
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from .._version import __version__
from ..errors import KeyposeError
from ..outputs import write_text

#: The model of the paper's VLM step.
DEFAULT_MODEL = "qwen3-vl-235b-a22b-instruct"
#: Environment variables read for the configuration.
BASE_URL_ENV = "KEYPOSE_VLM_BASE_URL"
MODEL_ENV = "KEYPOSE_VLM_MODEL"
DEFAULT_API_KEY_ENV = "KEYPOSE_VLM_API_KEY"
CACHE_DIR_ENV = "KEYPOSE_CACHE_DIR"
#: HTTP statuses worth another try.
RETRY_STATUSES = (408, 409, 425, 429, 500, 502, 503, 504)


class VLMError(KeyposeError):
    """The VLM server could not be reached, refused the request or sent something unusable."""


@dataclass(frozen=True)
class ChatAnswer:
    """One answer of the model."""

    text: str
    model: str
    finish_reason: str | None = None
    cached: bool = False
    usage: dict | None = None


def chat_url(base_url: str) -> str:
    """The chat-completions endpoint of a base URL such as ``http://host:8000/v1``."""
    url = base_url.strip().rstrip("/")
    if not url.startswith(("http://", "https://")):
        raise VLMError(f"VLM base URL must start with http:// or https://, got {base_url!r}")
    return url if url.endswith("/chat/completions") else url + "/chat/completions"


def default_cache_dir() -> Path:
    """``$KEYPOSE_CACHE_DIR/vlm``, else ``$XDG_CACHE_HOME/keypose/vlm``, else
    ``~/.cache/keypose/vlm``."""
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV]) / "vlm"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "keypose" / "vlm"


class ResponseCache:
    """Answers on disk, one JSON file per request, named by the SHA-256 of the request body
    (model, messages with their images, sampling parameters). Writes are atomic."""

    def __init__(self, directory: str | Path | None = None):
        self.directory = Path(directory) if directory is not None else default_cache_dir()

    def _path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def get(self, key: str) -> ChatAnswer | None:
        path = self._path(key)
        try:
            entry = json.loads(path.read_text())
            return ChatAnswer(
                text=entry["answer"],
                model=entry["model"],
                finish_reason=entry.get("finish_reason"),
                cached=True,
                usage=entry.get("usage"),
            )
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError):
            return None  # a damaged entry is a miss; it is replaced on the next put

    def put(self, key: str, answer: ChatAnswer) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)
        entry = {
            "model": answer.model,
            "answer": answer.text,
            "finish_reason": answer.finish_reason,
            "usage": answer.usage,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "keypose_version": __version__,
        }
        return write_text(self._path(key), json.dumps(entry))


class _NoRedirects(urllib.request.HTTPRedirectHandler):
    """Turns every redirect into an HTTPError, so that no request (and no API key) is sent on."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        return None


#: The opener of every VLM request: urllib's default, without following redirects.
_OPENER = urllib.request.build_opener(_NoRedirects)
#: The largest answer accepted by default (bytes): a chat completion is a few kilobytes.
MAX_ANSWER_BYTES = 32 << 20


class ChatClient:
    """Sends chat-completions requests; see the module docstring for the configuration.

    ``timeout`` (seconds) bounds each attempt as a whole (connecting, and reading an answer that
    arrives slowly); ``retries`` more attempts follow a 429, a 5xx, a timeout or a refused
    connection, after ``backoff * 2**attempt`` seconds (at most ``max_backoff``; a
    ``Retry-After`` header is honoured within that bound). An answer larger than
    ``max_answer_bytes`` is refused. Redirects are not followed (they would carry the API key
    to wherever they point), and the key never appears in a message.
    """

    def __init__(
        self,
        base_url: str | None = None,
        model: str | None = None,
        *,
        api_key_env: str = DEFAULT_API_KEY_ENV,
        timeout: float = 120.0,
        retries: int = 4,
        backoff: float = 1.0,
        max_backoff: float = 30.0,
        temperature: float = 0.0,
        max_tokens: int = 4096,
        cache: ResponseCache | None = None,
        verbose: bool = True,
        max_answer_bytes: int = MAX_ANSWER_BYTES,
    ):
        base_url = base_url or os.environ.get(BASE_URL_ENV)
        if not base_url:
            raise VLMError(
                f"no VLM server configured: pass --base-url or set {BASE_URL_ENV} "
                "(e.g. http://localhost:8000/v1 for a local vLLM server)"
            )
        self.url = chat_url(base_url)
        self.model = model or os.environ.get(MODEL_ENV) or DEFAULT_MODEL
        self.api_key_env = api_key_env
        if timeout <= 0:
            raise VLMError(f"timeout must be positive, got {timeout}")
        if retries < 0:
            raise VLMError(f"retries must be >= 0, got {retries}")
        self.timeout, self.retries = float(timeout), int(retries)
        self.backoff, self.max_backoff = float(backoff), float(max_backoff)
        self.temperature, self.max_tokens = float(temperature), int(max_tokens)
        self.cache = cache
        self.verbose = verbose
        self.max_answer_bytes = int(max_answer_bytes)

    # -- requests ------------------------------------------------------------------------------

    def body(self, messages: list[dict]) -> dict:
        return {
            "model": self.model,
            "messages": messages,
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
        }

    def request_key(self, messages: list[dict]) -> str:
        """The cache key of a request: SHA-256 of its canonical JSON body."""
        text = json.dumps(self.body(messages), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def cached(self, messages: list[dict]) -> ChatAnswer | None:
        return self.cache.get(self.request_key(messages)) if self.cache is not None else None

    def remember(self, messages: list[dict], answer: ChatAnswer) -> None:
        if self.cache is not None and not answer.cached:
            self.cache.put(self.request_key(messages), answer)

    def _headers(self) -> dict:
        headers = {
            "Content-Type": "application/json",
            "Accept": "application/json",
            "User-Agent": f"keypose/{__version__}",
        }
        key = os.environ.get(self.api_key_env, "").strip()
        if key:
            headers["Authorization"] = f"Bearer {key}"
        return headers

    def complete(self, messages: list[dict]) -> ChatAnswer:
        """The model's answer to ``messages`` (not cached here: see :meth:`remember`)."""
        data = json.dumps(self.body(messages)).encode()
        attempts = self.retries + 1
        last = ""
        for attempt in range(attempts):
            retry_after = None
            request = urllib.request.Request(self.url, data=data, headers=self._headers(), method="POST")
            try:
                deadline = time.monotonic() + self.timeout
                with _OPENER.open(request, timeout=self.timeout) as response:
                    raw = self._read_bounded(response, deadline)
                return self._answer(raw)
            except urllib.error.HTTPError as error:
                if 300 <= error.code < 400:
                    raise VLMError(
                        self._redact(
                            f"VLM server {self.url} answered HTTP {error.code}, a redirect to "
                            f"{error.headers.get('Location') if error.headers else '?'}; keypose does "
                            "not follow redirects (they would carry the API key): use the final URL "
                            "as --base-url"
                        )
                    ) from None
                detail = self._redact(_error_detail(error))
                if error.code not in RETRY_STATUSES:
                    raise VLMError(self._refusal(error.code, detail)) from None
                last = f"HTTP {error.code}{': ' + detail if detail else ''}"
                retry_after = _retry_after(error.headers.get("Retry-After") if error.headers else None)
            except urllib.error.URLError as error:
                reason = error.reason
                if isinstance(reason, (socket.timeout, TimeoutError)):
                    last = f"no answer within {self.timeout:g} s (timeout; raise --timeout)"
                else:
                    last = (
                        f"cannot connect ({getattr(reason, 'strerror', None) or reason}); "
                        f"is the server running? set --base-url or {BASE_URL_ENV}"
                    )
            except (socket.timeout, TimeoutError):
                last = f"no answer within {self.timeout:g} s (timeout; raise --timeout)"
            except (ConnectionError, OSError, http.client.HTTPException) as error:
                last = f"connection failed ({type(error).__name__}: {error})"
            if attempt + 1 < attempts:
                delay = min(self.max_backoff, self.backoff * 2**attempt)
                if retry_after is not None:
                    delay = min(self.max_backoff, max(retry_after, 0.0))
                if self.verbose:
                    print(
                        f"keypose: VLM request failed ({last}); retrying in {delay:.1f} s ({attempt + 2}/{attempts})",
                        file=sys.stderr,
                    )
                time.sleep(delay)
        raise VLMError(
            self._redact(
                f"VLM server {self.url}: {last} (gave up after {attempts} attempt{'s' if attempts > 1 else ''})"
            )
        )

    def _read_bounded(self, response, deadline: float) -> bytes:
        """The answer's bytes, within the deadline and the size limit."""
        chunks, size = [], 0
        while True:
            if time.monotonic() > deadline:
                raise TimeoutError("the answer did not arrive within the timeout")
            chunk = response.read1(1 << 16)
            if not chunk:
                return b"".join(chunks)
            size += len(chunk)
            if size > self.max_answer_bytes:
                raise VLMError(
                    f"VLM server {self.url} sent more than {self.max_answer_bytes} "
                    "bytes; refusing the answer (raise max_answer_bytes if it is real)"
                )
            chunks.append(chunk)

    def _redact(self, text: str) -> str:
        """``text`` with the API key replaced by ``***``."""
        key = os.environ.get(self.api_key_env, "").strip()
        return text.replace(key, "***") if len(key) >= 4 else text

    def _refusal(self, code: int, detail: str) -> str:
        hint = ""
        if code in (401, 403):
            hint = (
                f"; check the API key in ${self.api_key_env}"
                if os.environ.get(self.api_key_env)
                else f"; the server wants an API key: set ${self.api_key_env}"
            )
        elif code == 404:
            hint = f"; check the base URL (usually ending in /v1) and the model name {self.model!r}"
        elif code == 400:
            hint = "; the server rejected the request (too many images or tokens for the model?)"
        return f"VLM server {self.url} answered HTTP {code}{': ' + detail if detail else ''}{hint}"

    def _answer(self, raw: bytes) -> ChatAnswer:
        try:
            body = json.loads(raw)
            choice = body["choices"][0]
            message = choice["message"]
            content = message.get("content")
        except (ValueError, KeyError, IndexError, TypeError, AttributeError):
            raise VLMError(
                self._redact(f"VLM server {self.url} sent a response that is not a chat completion: {raw[:200]!r}")
            ) from None
        if isinstance(content, list):  # content parts
            content = "".join(part.get("text", "") for part in content if isinstance(part, dict))
        if content is None:
            content = ""
        if not isinstance(content, str):
            raise VLMError(f"VLM server {self.url}: message content is {type(content).__name__}, not text")
        return ChatAnswer(
            text=content,
            model=str(body.get("model") or self.model),
            finish_reason=choice.get("finish_reason"),
            usage=body.get("usage"),
        )


def _error_detail(error: urllib.error.HTTPError) -> str:
    try:
        raw = error.read()
    except OSError:
        return ""
    try:
        body = json.loads(raw)
        detail = body.get("error", body)
        if isinstance(detail, dict):
            detail = detail.get("message") or json.dumps(detail)
        text = str(detail)
    except (ValueError, AttributeError):
        text = raw.decode("utf-8", "replace")
    text = " ".join(text.split())
    return text[:300] + ("..." if len(text) > 300 else "")


def _retry_after(value: str | None) -> float | None:
    if not value:
        return None
    try:
        return float(value)
    except ValueError:
        return None
