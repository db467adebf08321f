"""LLM planner for any OpenAI-compatible chat-completions endpoint (vLLM, llama.cpp server,
Ollama, hosted APIs).

Configuration (:class:`LLMConfig`, or the environment): ``MI_MSDI_LLM_BASE_URL`` (e.g.
``http://localhost:8000/v1``), ``MI_MSDI_LLM_MODEL``, and the API key in ``MI_MSDI_LLM_API_KEY``
or ``OPENAI_API_KEY`` (or the password of the URL's user-info), ``MI_MSDI_LLM_TIMEOUT`` (the
wall-clock deadline of a planning call, default 60 s). The reply is untrusted input: size-limited, parsed as JSON (never
evaluated), validated against the plan schema and the scene, with bounded retries that feed the
validation error back. Falls back to the built-in planner only when allowed, and says so.
"""

from __future__ import annotations

import http.client
import json
import math
import os
import socket
import threading
import time
import urllib.parse
from dataclasses import dataclass
from importlib.resources import files

from .audit import audit
from .builtin import plan_builtin
from .plan import PLAN_SCHEMA, Plan, PlanError, SceneDescription, extract_json, parse_plan
from .refine import refine


@dataclass
class LLMConfig:
    base_url: str
    model: str = "default"
    api_key: str | None = None
    timeout: float = 60.0  # seconds for the whole planning call: connect, every read, every retry
    retries: int = 2  # extra attempts after an invalid reply
    max_reply: int = 65536  # characters
    temperature: float = 0.2
    allow_fallback: bool = False  # use the built-in planner when the LLM fails

    def __post_init__(self):
        if not (isinstance(self.timeout, (int, float)) and math.isfinite(self.timeout) and self.timeout > 0):
            raise PlanError(f"LLM timeout {self.timeout!r}: expected a finite number of seconds > 0")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or not 0 <= self.retries <= 10:
            raise PlanError(f"LLM retries {self.retries!r}: expected an integer in [0, 10]")

    @classmethod
    def from_env(cls, **overrides) -> "LLMConfig | None":
        """From ``MI_MSDI_LLM_BASE_URL``, ``MI_MSDI_LLM_MODEL``, ``MI_MSDI_LLM_API_KEY`` (or
        ``OPENAI_API_KEY``) and ``MI_MSDI_LLM_TIMEOUT``; keyword arguments given as None are ignored."""
        overrides = {k: v for k, v in overrides.items() if v is not None}
        url = overrides.pop("base_url", None) or os.environ.get("MI_MSDI_LLM_BASE_URL")
        if not url:
            return None
        if "timeout" not in overrides and os.environ.get("MI_MSDI_LLM_TIMEOUT"):
            try:
                overrides["timeout"] = float(os.environ["MI_MSDI_LLM_TIMEOUT"])
            except ValueError:
                raise PlanError(
                    f"MI_MSDI_LLM_TIMEOUT={os.environ['MI_MSDI_LLM_TIMEOUT']!r}: expected seconds, e.g. 60"
                ) from None
        return cls(
            base_url=url,
            model=overrides.pop("model", None) or os.environ.get("MI_MSDI_LLM_MODEL", "default"),
            api_key=os.environ.get("MI_MSDI_LLM_API_KEY") or os.environ.get("OPENAI_API_KEY"),
            **overrides,
        )

    def public(self) -> dict:
        """The settings that may be written to files and logs: no key, the URL redacted."""
        return {
            "base_url": redact_url(self.base_url),
            "model": self.model,
            "timeout": self.timeout,
            "retries": self.retries,
            "temperature": self.temperature,
            "allow_fallback": self.allow_fallback,
        }

    def __repr__(self) -> str:  # never print the key
        return f"LLMConfig({self.public()})"


def redact_url(url: str) -> str:
    """``https://user:key@host/v1?api-key=K`` -> ``https://***@host/v1?api-key=***``."""
    try:
        u = urllib.parse.urlsplit(url)
    except ValueError:
        return "<unparseable URL>"
    netloc = u.netloc
    if "@" in netloc:
        netloc = "***@" + netloc.rsplit("@", 1)[1]
    query = "&".join(f"{k}=***" for k, _ in urllib.parse.parse_qsl(u.query, keep_blank_values=True))
    return urllib.parse.urlunsplit((u.scheme, netloc, u.path, query, ""))


def _prompt_file(name: str) -> str:
    return (files("mi_msdi.planning") / "prompts" / name).read_text()


def build_messages(scene: SceneDescription) -> list[dict]:
    msgs = [{"role": "system", "content": _prompt_file("system.md")}]
    for ex in json.loads(_prompt_file("examples.json")):
        msgs.append({"role": "user", "content": json.dumps(ex["scene"])})
        msgs.append({"role": "assistant", "content": json.dumps(ex["reply"])})
    msgs.append({"role": "user", "content": json.dumps(scene.to_json())})
    return msgs


class LLMPlanner:
    """The endpoint is untrusted network code: redirects are never followed (a 3xx is an error,
    so credentials never reach another origin), one wall-clock deadline (``timeout``) bounds the
    connection, every read and every retry (a watchdog closes the socket when it passes), the
    reply size is capped, and the key and URL credentials appear in no message or file."""

    def __init__(self, cfg: LLMConfig):
        try:
            u = urllib.parse.urlsplit(cfg.base_url)
            port = u.port
        except ValueError as e:
            raise PlanError(f"LLM base URL {redact_url(cfg.base_url)!r} is malformed ({e})") from None
        if u.scheme not in ("http", "https") or not u.hostname:
            raise PlanError(
                f"LLM base URL {redact_url(cfg.base_url)!r} must start with http:// or https:// "
                "and name a host, e.g. http://localhost:8000/v1"
            )
        self.cfg = cfg
        self._https = u.scheme == "https"
        self._host, self._port = u.hostname, port
        self._path = u.path.rstrip("/") + "/chat/completions" + (f"?{u.query}" if u.query else "")
        self._key = cfg.api_key or (urllib.parse.unquote(u.password) if u.password else None)
        self.url = redact_url(cfg.base_url.rstrip("/") + "/chat/completions")

    def _post(self, messages: list[dict], deadline: float) -> str:
        url, limit = self.url, self.cfg.max_reply * 4
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise PlanError(
                f"LLM endpoint {url} timed out: no valid reply within the {self.cfg.timeout:g} s "
                "deadline (MI_MSDI_LLM_TIMEOUT)"
            )
        body = json.dumps(
            {
                "model": self.cfg.model,
                "messages": messages,
                "temperature": self.cfg.temperature,
                "response_format": {"type": "json_object"},
            }
        ).encode()
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self._key:
            headers["Authorization"] = f"Bearer {self._key}"
        cls = http.client.HTTPSConnection if self._https else http.client.HTTPConnection
        conn = cls(self._host, self._port, timeout=remaining)
        expired = threading.Event()
        sockets = []  # the connection's socket, kept: http.client drops conn.sock once the reply starts

        def watchdog():
            expired.set()
            for sock in sockets or [conn.sock]:
                if sock is not None:
                    try:
                        sock.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass

        timer = threading.Timer(remaining, watchdog)
        timer.daemon = True
        timer.start()
        try:
            conn.connect()
            sockets.append(conn.sock)
            if expired.is_set():
                raise TimeoutError
            conn.request("POST", self._path, body=body, headers=headers)
            resp = conn.getresponse()
            if 300 <= resp.status < 400:
                raise PlanError(
                    f"LLM endpoint {url} answered HTTP {resp.status} (a redirect); redirects are not "
                    "followed so that credentials stay with this host: give the final URL"
                )
            if resp.status != 200:
                raise PlanError(f"LLM endpoint {url} answered HTTP {resp.status} {resp.reason}")
            chunks, size = [], 0
            while size <= limit:  # read1: what has arrived, so that a slow drip meets the deadline
                if expired.is_set() or time.monotonic() > deadline:
                    raise TimeoutError
                chunk = resp.read1(min(65536, limit + 1 - size))
                if not chunk:
                    break
                chunks.append(chunk)
                size += len(chunk)
            if expired.is_set():
                raise TimeoutError
            raw = b"".join(chunks)
        except PlanError:
            raise
        except (OSError, http.client.HTTPException) as e:
            if expired.is_set() or isinstance(e, TimeoutError):
                raise PlanError(
                    f"LLM endpoint {url} timed out: no complete reply within the "
                    f"{self.cfg.timeout:g} s deadline (MI_MSDI_LLM_TIMEOUT)"
                ) from None
            raise PlanError(f"LLM endpoint {url} is unreachable ({type(e).__name__}: {e})") from None
        finally:
            timer.cancel()
            conn.close()
        if len(raw) > limit:
            raise PlanError(f"LLM reply is larger than {limit} bytes")
        try:
            data = json.loads(raw)
            return self.scrub(str(data["choices"][0]["message"]["content"]))
        except (ValueError, KeyError, IndexError, TypeError):
            raise PlanError(f"LLM endpoint {url} did not return an OpenAI chat completion") from None

    def scrub(self, text: str) -> str:
        """``text`` with the API key (and its URL-quoted form) replaced by ``***``: what the
        endpoint returns reaches plan.json, log.txt and stdout, and may echo the key."""
        if self._key and len(self._key) >= 4:
            for form in {self._key, urllib.parse.quote(self._key, safe=""), json.dumps(self._key)[1:-1]}:
                text = text.replace(form, "***")
        return text

    def plan(self, scene: SceneDescription, check=None) -> Plan:
        """Ask for a plan; an invalid reply (schema, scene, or ``check(plan)`` raising PlanError,
        e.g. a waypoint inside an object) is retried with the error fed back."""
        deadline = time.monotonic() + self.cfg.timeout
        messages = build_messages(scene)
        last = None
        for attempt in range(self.cfg.retries + 1):
            reply = self._post(messages, deadline)
            try:
                p = parse_plan(extract_json(reply, self.cfg.max_reply), scene, planner="llm")
                if check is not None:
                    check(p)
                if attempt:
                    p.notes.append(f"LLM reply valid after {attempt} retr{'y' if attempt == 1 else 'ies'}")
                return p
            except PlanError as e:
                last = e
                messages = messages + [
                    {"role": "assistant", "content": reply[:2000]},
                    {
                        "role": "user",
                        "content": f"Your reply was invalid: {e}. Reply with one JSON "
                        f"object that follows the schema, nothing else.",
                    },
                ]
        raise type(last)(f"LLM reply invalid after {self.cfg.retries + 1} attempts: {last}")  # PlanIncomplete stays one


def make_plan(scene: SceneDescription, llm: LLMConfig | None = None, check=None, best_effort: bool = False) -> Plan:
    """Plan with the LLM when configured (falling back to the built-in planner on any LLM
    failure only if the configuration allows it), else with the built-in planner. ``check(plan)``
    validates a plan further (default: :func:`~mi_msdi.planning.refine.refine`, which refuses a
    waypoint inside an object); LLM plans that fail it are retried, then fall back if allowed.

    Every plan is read against its instruction (:func:`~mi_msdi.planning.audit.audit`): one that
    leaves a part out (an action, a manner, a facing, a path shape, a turn) is refused with the
    parts named (an LLM is asked again first), or, with ``best_effort``, kept with a note of them."""
    if check is None:

        def check(p):
            refine(p, scene)

    def judge(p: Plan) -> Plan:
        a = audit(scene.instruction, p)
        p.understood, p.dropped = a.understood, a.dropped
        if p.dropped and not best_effort:
            raise PlanIncomplete(f"the plan leaves out {', '.join(p.dropped)}")
        return p

    def complete(p: Plan) -> Plan:
        if judge(p).dropped:
            p.notes.append(f"best effort: not carried out {', '.join(p.dropped)}")
        return p

    def refuse(e: PlanError, who: str, hint: str):
        raise PlanIncomplete(
            f"{scene.instruction!r}: {who} planner cannot carry it out: {e}; {hint}, or add "
            f"--best-effort to carry out the rest"
        ) from None

    if llm is None:
        try:
            return complete(plan_builtin(scene))
        except PlanIncomplete as e:
            refuse(e, "the built-in", "rephrase it or configure an LLM endpoint (MI_MSDI_LLM_BASE_URL)")
    try:
        return complete(LLMPlanner(llm).plan(scene, lambda p: (check(p), judge(p))))
    except PlanError as e:
        if not llm.allow_fallback:
            if isinstance(e, PlanIncomplete):
                refuse(e, "the LLM", "rephrase it")
            raise
        p = plan_builtin(scene)
        p.notes.append(f"LLM planner failed ({e}); fell back to the built-in planner as allowed")
        try:
            return complete(p)
        except PlanIncomplete as e2:
            refuse(e2, "the built-in (fallback)", "rephrase it")


class PlanIncomplete(PlanError):
    """A plan that leaves part of its instruction out (refused unless a best effort is asked for)."""


__all__ = ["LLMConfig", "LLMPlanner", "make_plan", "PLAN_SCHEMA"]
