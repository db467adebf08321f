"""LLM planner for any OpenAI-compatible chat-completions endpoint (vLLM, llama.cpp server,
Ollama, hosted APIs).

Configuration (:class:`LLMConfig`, or the environment): ``MI_MSDI_LLM_BASE_URL`` (e.g.
``http://localhost:8000/v1``), ``MI_MSDI_LLM_MODEL``, and the API key in ``MI_MSDI_LLM_API_KEY``
or ``OPENAI_API_KEY``. The reply is untrusted input: size-limited, parsed as JSON (never
evaluated), validated against the plan schema and the scene, with bounded retries that feed the
validation error back. Falls back to the built-in planner only when allowed, and says so.
"""

from __future__ import annotations

import json
import os
import socket
import urllib.error
import urllib.request
from dataclasses import dataclass
from importlib.resources import files

from .builtin import plan_builtin
from .plan import PLAN_SCHEMA, Plan, PlanError, SceneDescription, extract_json, parse_plan


@dataclass
class LLMConfig:
    base_url: str
    model: str = "default"
    api_key: str | None = None
    timeout: float = 30.0  # seconds per request
    retries: int = 2  # extra attempts after an invalid reply
    max_reply: int = 65536  # characters
    temperature: float = 0.2
    allow_fallback: bool = False  # use the built-in planner when the LLM fails

    @classmethod
    def from_env(cls, **overrides) -> "LLMConfig | None":
        url = overrides.pop("base_url", None) or os.environ.get("MI_MSDI_LLM_BASE_URL")
        if not url:
            return None
        return cls(base_url=url, model=overrides.pop("model", None) or os.environ.get("MI_MSDI_LLM_MODEL", "default"),
                   api_key=os.environ.get("MI_MSDI_LLM_API_KEY") or os.environ.get("OPENAI_API_KEY"), **overrides)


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
    def __init__(self, cfg: LLMConfig):
        if not cfg.base_url.startswith(("http://", "https://")):
            raise PlanError(f"LLM base URL {cfg.base_url!r} must start with http:// or https://")
        self.cfg = cfg

    def _post(self, messages: list[dict]) -> str:
        url = self.cfg.base_url.rstrip("/") + "/chat/completions"
        body = json.dumps({"model": self.cfg.model, "messages": messages, "temperature": self.cfg.temperature,
                           "response_format": {"type": "json_object"}}).encode()
        headers = {"Content-Type": "application/json"}
        if self.cfg.api_key:
            headers["Authorization"] = f"Bearer {self.cfg.api_key}"
        req = urllib.request.Request(url, data=body, headers=headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.cfg.timeout) as resp:
                raw = resp.read(self.cfg.max_reply * 4 + 1)
        except (socket.timeout, TimeoutError):
            raise PlanError(f"LLM endpoint {url} timed out after {self.cfg.timeout:g} s") from None
        except urllib.error.HTTPError as e:
            raise PlanError(f"LLM endpoint {url} answered HTTP {e.code} {e.reason}") from None
        except urllib.error.URLError as e:
            reason = e.reason
            if isinstance(reason, (socket.timeout, TimeoutError)):
                raise PlanError(f"LLM endpoint {url} timed out after {self.cfg.timeout:g} s") from None
            raise PlanError(f"LLM endpoint {url} is unreachable ({reason})") from None
        if len(raw) > self.cfg.max_reply * 4:
            raise PlanError(f"LLM reply is larger than {self.cfg.max_reply * 4} bytes")
        try:
            data = json.loads(raw)
            return str(data["choices"][0]["message"]["content"])
        except (ValueError, KeyError, IndexError, TypeError):
            raise PlanError(f"LLM endpoint {url} did not return an OpenAI chat completion") from None

    def plan(self, scene: SceneDescription) -> Plan:
        messages = build_messages(scene)
        last = None
        for attempt in range(self.cfg.retries + 1):
            reply = self._post(messages)
            try:
                p = parse_plan(extract_json(reply, self.cfg.max_reply), scene, planner="llm")
                if attempt:
                    p.notes.append(f"LLM reply valid after {attempt} retr{'y' if attempt == 1 else 'ies'}")
                return p
            except PlanError as e:
                last = e
                messages = messages + [{"role": "assistant", "content": reply[:2000]},
                                       {"role": "user", "content": f"Your reply was invalid: {e}. Reply with one JSON "
                                                                   f"object that follows the schema, nothing else."}]
        raise PlanError(f"LLM reply invalid after {self.cfg.retries + 1} attempts: {last}")


def make_plan(scene: SceneDescription, llm: LLMConfig | None = None) -> Plan:
    """Plan with the LLM when configured (falling back to the built-in planner only if the
    configuration allows it), else with the built-in planner."""
    if llm is None:
        return plan_builtin(scene)
    try:
        return LLMPlanner(llm).plan(scene)
    except PlanError as e:
        if not llm.allow_fallback:
            raise
        p = plan_builtin(scene)
        p.notes.append(f"LLM planner failed ({e}); fell back to the built-in planner as allowed")
        return p


__all__ = ["LLMConfig", "LLMPlanner", "make_plan", "PLAN_SCHEMA"]
