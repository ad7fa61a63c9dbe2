"""Typed run configuration: defaults, per-task presets, validation with messages that say what to change.

Precedence: the defaults below < the task's ``train_defaults`` < what the user sets (CLI flags /
``--set key=value`` / the Python API). The resolved config is saved as ``config.json`` in every
run folder, and a run can be rebuilt from it alone.

Every field has a type, a range and (numbers) a finite check, enforced by pydantic in strict
mode: an integer field takes integers only (not ``true``, not ``2.5``), a float field takes
numbers but not booleans, strings, NaN or infinities. Sizes are bounded by what a run can use;
a bad value raises :class:`ConfigError` with one line per problem, each naming its field.
"""

from __future__ import annotations

import json
import os
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from edison.core.meta import METHODS, parse_method

__all__ = ["Config", "ConfigError", "FIXED_AT_START", "OLDER_RUNS", "WHERE_IT_RUNS", "apply_overrides",
           "available_cores", "cpu_affinity", "parse_value", "resolve", "resolve_auto", "with_older_runs"]


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message says what to change."""


def _int(lo: int, hi: int) -> Any:
    return Annotated[int, Field(ge=lo, le=hi)]


def _float(*, gt: float | None = None, ge: float | None = None, le: float | None = None) -> Any:
    return Annotated[float, Field(gt=gt, ge=ge, le=le)]


BIG = 10**12

#: Settings given at the start of a run (its identity); ``--set`` cannot change them.
FIXED_AT_START = ("task", "method", "p", "seed", "steps", "task_args", "design")
#: Settings that say where a run computes, not what: a resumed run may change them.
WHERE_IT_RUNS = ("learner_device",)


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, validate_assignment=True, allow_inf_nan=False,
                              validate_default=True)

    task: Annotated[str, Field(min_length=1, max_length=200)] = "tetris"  #: task name (or module:Class)
    method: Literal[METHODS] = "edison"  #: edison | fixed | transform2act | exploit
    p: _float(ge=0.0, le=1.0) | None = None  #: design-from-scratch probability for method "fixed"
    seed: _int(0, 2**31 - 1) = 0  #: seeds every random stream of the run
    steps: _int(1, BIG) = 150_000  #: environment steps to train for (design steps included)
    task_args: dict[str, Any] = Field(default_factory=dict)  #: keyword arguments of the task
    #: a fixed design (the task's JSON form): train only the controller on it (no design stage)
    design: dict[str, Any] | list[Any] | None = None

    # sampling
    num_envs: _int(1, 4096) = 16  #: control-env slots stepped together (one batched policy call per tick)
    batch_size: _int(1, 10**8) = 2048  #: steps per PPO iteration (whole trajectories, so slightly more)
    restart_min: _int(1, 4096) = 1  #: free slots that start new trajectories together (all, if fewer slots)
    workers: _int(1, 1024) | Literal["auto"] = 1  #: rollout workers, each with num_envs slots; the batch is split among them ("auto": see resolve_auto)

    # PPO
    gamma: _float(ge=0.0, le=1.0) = 0.99  #: discount
    lam: _float(ge=0.0, le=1.0) = 0.95  #: GAE lambda
    lr: _float(gt=0.0, le=1.0) = 3e-4  #: actor learning rate (Adam)
    critic_lr: _float(gt=0.0, le=1.0) = 1e-3  #: critic learning rate (Adam)
    epochs: _int(1, 1000) = 8  #: passes over each batch
    minibatch: _int(1, 10**8) = 512  #: samples per gradient step
    clip: _float(gt=0.0, le=10.0) = 0.2  #: PPO ratio clip
    vf_coef: _float(ge=0.0, le=1e6) = 0.5  #: value-loss weight
    ent_coef: _float(ge=0.0, le=1e6) = 0.01  #: entropy bonus
    max_grad_norm: _float(gt=0.0, le=1e9) = 0.5  #: gradient-norm clip of the actors (and of the critics, see below)
    clip_critic_grad: bool = True  #: clip the critics' gradient norm at max_grad_norm too
    adam_eps: _float(gt=0.0, le=1.0) = 1e-5  #: Adam's epsilon (both parameter groups)
    minibatch_by_stage: bool = False  #: re-sort each epoch's shuffled samples by stage (design samples together)
    drop_partial_minibatch: bool = False  #: skip an epoch's short last minibatch (unless it is the only one)
    target_kl: _float(gt=0.0, le=1e3) | None = None  #: stop an update's epochs early past this approx-KL
    hidden: Annotated[list[_int(1, 16384)], Field(min_length=1, max_length=16)] = \
        Field(default_factory=lambda: [256, 256])  #: hidden layer widths

    # design buffer and bandits
    buffer_size: _int(1, 10**6) = 500  #: design-buffer capacity N
    buffer_temperature: _float(gt=0.0, le=1e6) = 0.5  #: softmax temperature over standardised buffer values
    buffer_ema: _float(gt=0.0, le=1.0) = 0.3  #: weight of a new return when a stored design is refreshed
    reeval_every: _int(0, BIG) = 5  #: re-evaluate the best buffered designs every this many iterations (0: never)
    reeval_top: _int(1, 10**6) = 50  #: highest-valued buffered designs re-evaluated per round
    reeval_episodes: _int(1, 10**4) = 4  #: episodes per re-evaluated design
    reeval_deterministic: bool = False  #: re-evaluated values are the mode-action scores (default: means of sampled episodes, like the training returns they replace)
    bandits: _int(1, 1000) = 7  #: bandits in the population K
    bandit_window: _int(1, 10**6) = 100  #: recent returns per arm that define its value

    # evaluation, checkpoints
    eval_every: _int(1, BIG) = 1  #: evaluate every this many iterations (and at the end)
    eval_episodes: _int(1, 10**5) = 8  #: deterministic episodes per evaluation
    top_k: _int(1, 10**4) = 5  #: buffered designs re-evaluated for the top-k scores
    checkpoint_every: _int(1, BIG) = 5  #: iterations between checkpoints (and at the end)
    keep_checkpoints: _int(1, 10**4) = 3  #: newest checkpoints kept on disk
    torch_threads: _int(1, 1024) | Literal["auto"] = 1  #: torch threads of this run, and threads of a CPU update's minibatch ("auto": see resolve_auto)
    learner_device: Literal["cpu", "cuda"] = "cpu"  #: where the PPO update runs (rollouts always sample on the CPU)

    @model_validator(mode="before")
    @classmethod
    def _fixed_with_p(cls, data: Any) -> Any:
        """``method="fixed:P"`` is method ``fixed`` with ``p=P``, as on the command line."""
        method = data.get("method") if isinstance(data, dict) else None
        if isinstance(method, str) and method.startswith("fixed:"):
            name, p = parse_method(method)  # ValueError: p is not a number or not in [0, 1]
            if data.get("p") is not None and data["p"] != p:
                raise ValueError(f"method {method!r} and p {data['p']!r} disagree; give p once")
            data = {**data, "method": name, "p": p}
        return data

    @model_validator(mode="after")
    def _together(self) -> "Config":
        if self.method == "fixed" and self.p is None:
            raise ValueError("method 'fixed' needs p in [0, 1]: give p (--p P) or write the method as fixed:P, "
                             "e.g. fixed:0.5")
        if self.method != "fixed" and self.p is not None:
            raise ValueError(f"p is only used by method 'fixed' (method is {self.method!r}); drop --p")
        per_worker = self.batch_size // (1 if self.workers == "auto" else self.workers)
        if self.num_envs > max(per_worker, 1):
            raise ValueError(f"num_envs ({self.num_envs}) is more than a worker's share of batch_size "
                             f"({self.batch_size} // {self.workers} workers = {per_worker}): every slot starts a whole "
                             f"trajectory, so lower num_envs or raise batch_size")
        for name in ("task_args", "design"):
            try:
                json.dumps(getattr(self, name), allow_nan=False)
            except (TypeError, ValueError) as e:
                raise ValueError(f"{name} must be plain JSON values (no NaN or infinity): {e}") from None
        return self

    def __setattr__(self, name: str, value: Any) -> None:
        try:
            super().__setattr__(name, value)
        except ValidationError as e:
            raise ConfigError(_message(e, "config")) from None

    # -- helpers -------------------------------------------------------------------------------
    @property
    def label(self) -> str:
        return f"fixed:{self.p:g}" if self.method == "fixed" else self.method

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="python")

    @classmethod
    def fields(cls) -> list[str]:
        return list(cls.model_fields)

    @classmethod
    def build(cls, data: Any, where: str = "config") -> "Config":
        """A validated config from a mapping; :class:`ConfigError` names every bad field."""
        if not isinstance(data, dict):
            raise ConfigError(f"{where} must be a JSON object (got {type(data).__name__})")
        try:
            return cls.model_validate(data)
        except ValidationError as e:
            raise ConfigError(_message(e, where)) from None

    @classmethod
    def from_json(cls, data: Any) -> "Config":
        """A config from its JSON form (a run folder's or a checkpoint's); keys missing there take
        their defaults (older run folders), except the settings in :data:`OLDER_RUNS`, which take
        the value such runs were trained with."""
        if isinstance(data, dict):
            data = with_older_runs(data)
        return cls.build(data, "config")


#: Settings added after runs were trained without them, and the behaviour those runs had: a
#: stored config without the key means that value, so resuming an older run goes on as it began.
OLDER_RUNS: dict[str, Any] = {"reeval_deterministic": True}


def with_older_runs(data: dict[str, Any]) -> dict[str, Any]:
    """A stored config's JSON with each missing :data:`OLDER_RUNS` key set to its older value."""
    return {**{k: v for k, v in OLDER_RUNS.items() if k not in data}, **data}


def cpu_affinity() -> list[int] | None:
    """The cores this process may run on (its CPU affinity, which containers and ``taskset``
    narrow), sorted; None on a platform without affinity."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:
        return None


def available_cores() -> int:
    """How many cores this process may run on (:func:`cpu_affinity`; else the machine's count)."""
    cores = cpu_affinity()
    return max(len(cores), 1) if cores is not None else max(os.cpu_count() or 1, 1)


def resolve_auto(cfg: Config, cores: int | None = None) -> Config:
    """``cfg`` with ``workers`` and ``torch_threads`` ``"auto"`` replaced by numbers for ``cores``
    (default: :func:`available_cores`); unchanged when neither is ``"auto"``.

    The rule: sampling and the update take turns (a worker waits while the driver updates, and
    the other way round), so each may use every core: ``workers`` = cores, one torch thread
    each, but no more workers than give each worker a share of the batch of at least
    ``num_envs`` steps; ``torch_threads`` = cores for the update. A run writes the numbers into
    its ``config.json``, so it is rebuilt (and resumed) with them on any machine.
    """
    if cfg.workers != "auto" and cfg.torch_threads != "auto":
        return cfg
    cores = available_cores() if cores is None else max(int(cores), 1)
    data = cfg.to_json()
    if cfg.workers == "auto":
        data["workers"] = max(1, min(cores, 1024, cfg.batch_size // cfg.num_envs))
    if cfg.torch_threads == "auto":
        data["torch_threads"] = min(cores, 1024)
    return Config.build(data)


def _message(err: ValidationError, where: str) -> str:
    parts = []
    done: set[str] = set()
    errors = err.errors(include_url=False)
    for e in errors:
        loc = ".".join(str(x) for x in e["loc"])
        field = str(e["loc"][0]) if e["loc"] else ""
        if field in _AUTO_FIELDS and len(e["loc"]) == 2:  # int | "auto": one message per field, not per branch
            if field in done:
                continue
            done.add(field)
            bound = next((x for x in errors if x["loc"][:1] == (field,) and x["type"] in _BOUNDS), None)
            if bound is not None:  # an integer out of range: say the range
                e, loc = bound, field
            else:
                parts.append(f"{field} must be a positive integer or \"auto\" (got {_short(e.get('input'))})")
                continue
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            parts.append(f"unknown {where} key {loc!r}; known keys: {', '.join(Config.fields())}")
        elif e["type"] == "value_error" and not loc:
            parts.append(msg)  # a rule across fields: its message names them
        else:
            if e["type"] == "literal_error" and loc == "method":
                msg = f"must be one of: {', '.join(METHODS)}"
            elif e["type"] == "literal_error" and loc == "learner_device":
                msg = "must be one of: cpu, cuda"
            else:
                msg = _PLAIN.get(e["type"], msg).format(**e.get("ctx", {}))
            parts.append(f"{loc} {msg} (got {_short(e.get('input'))})")
    return "; ".join(parts)


_AUTO_FIELDS = ("workers", "torch_threads")
_BOUNDS = ("greater_than_equal", "less_than_equal")

_PLAIN = {
    "greater_than_equal": "must be >= {ge}", "greater_than": "must be > {gt}",
    "less_than_equal": "must be <= {le}", "less_than": "must be < {lt}",
    "int_type": "must be an integer", "float_type": "must be a number", "finite_number": "must be a finite number",
    "string_type": "must be text", "list_type": "must be a list", "dict_type": "must be an object",
    "too_short": "must have at least {min_length} item(s)", "too_long": "must have at most {max_length} item(s)",
    "string_too_short": "must not be empty", "string_too_long": "must be at most {max_length} characters",
}


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def parse_value(text: str) -> Any:
    """A ``--set`` value: JSON when it parses (numbers, lists, null, true/false), else the text.
    Non-standard JSON numbers (NaN, Infinity) stay text, so the field's type rejects them."""
    def reject(const: str) -> Any:
        raise ValueError(const)

    try:
        return json.loads(text, parse_constant=reject)
    except (ValueError, RecursionError):
        return text


def _apply_pairs(data: dict[str, Any], pairs: list[str]) -> dict[str, Any]:
    data = dict(data)
    task_args = dict(data.get("task_args") or {})
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise ConfigError(f"--set expects key=value (got {pair!r})")
        key = key.strip()
        if key.startswith("task."):
            if not key[5:]:
                raise ConfigError(f"--set {pair!r}: name the task argument, as task.NAME=VALUE")
            task_args[key[5:]] = parse_value(text)
            continue
        if key not in Config.model_fields or key in FIXED_AT_START:
            settable = [f for f in Config.fields() if f not in FIXED_AT_START]
            raise ConfigError(f"cannot --set {key!r}; settable keys: {', '.join(settable)} (and task.<arg>)")
        data[key] = parse_value(text)
    data["task_args"] = task_args
    return data


def apply_overrides(cfg: Config, pairs: list[str]) -> Config:
    """Apply ``key=value`` strings; ``task.key=value`` sets a task argument."""
    return Config.build(_apply_pairs(cfg.to_json(), list(pairs)), "--set")


def resolve(task_defaults: dict[str, Any], user: dict[str, Any], overrides: list[str] = ()) -> Config:
    """Defaults < task presets < user values < ``key=value`` overrides, validated once."""
    data: dict[str, Any] = {}
    for where, source in (("task default", task_defaults), ("setting", user)):
        for k, v in source.items():
            if k not in Config.model_fields:
                raise ConfigError(f"unknown {where} {k!r}; known keys: {', '.join(Config.fields())}")
            data[k] = dict(v) if k == "task_args" else v
    return Config.build(_apply_pairs(data, list(overrides)), "config")
