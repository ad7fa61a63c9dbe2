"""Typed run configuration: defaults, per-task presets, validation with messages that say what to change.

Precedence: the dataclass defaults below < the task's ``train_defaults`` < what the user sets
(CLI flags / ``--set key=value`` / the Python API). The resolved config is saved as
``config.json`` in every run folder, and a run can be rebuilt from it alone.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from edison.core.meta import METHODS, check_p


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message says what to change."""


@dataclass
class Config:
    task: str = "tetris"  #: registered task name
    method: str = "edison"  #: edison | fixed | transform2act | exploit
    p: float | None = None  #: design-from-scratch probability for method "fixed"
    seed: int = 0  #: seeds every random stream of the run
    steps: int = 150_000  #: environment steps to train for (design steps included)
    task_args: dict[str, Any] = field(default_factory=dict)  #: keyword arguments of the task
    #: a fixed design (the task's JSON form): train only the controller on it (no design stage)
    design: Any = None

    # sampling
    num_envs: int = 16  #: control-env slots stepped together (one batched policy call per tick)
    batch_size: int = 2048  #: steps per PPO iteration (whole trajectories, so slightly more)
    restart_min: int = 1  #: free slots that start new trajectories together (all, if fewer slots)
    workers: int = 1  #: rollout workers, each with num_envs slots; the batch is split among them

    # PPO
    gamma: float = 0.99  #: discount
    lam: float = 0.95  #: GAE lambda
    lr: float = 3e-4  #: actor learning rate (Adam)
    critic_lr: float = 1e-3  #: critic learning rate (Adam)
    epochs: int = 8  #: passes over each batch
    minibatch: int = 512  #: samples per gradient step
    clip: float = 0.2  #: PPO ratio clip
    vf_coef: float = 0.5  #: value-loss weight
    ent_coef: float = 0.01  #: entropy bonus
    max_grad_norm: float = 0.5  #: gradient-norm clip (actors and critics each)
    target_kl: float | None = None  #: stop an update's epochs early past this approx-KL
    hidden: list[int] = field(default_factory=lambda: [256, 256])  #: hidden layer widths

    # design buffer and bandits
    buffer_size: int = 500  #: design-buffer capacity N
    buffer_temperature: float = 0.5  #: softmax temperature over standardised buffer values
    buffer_ema: float = 0.3  #: weight of a new return when a stored design is refreshed
    reeval_every: int = 5  #: re-evaluate the best buffered designs every this many iterations (0: never)
    reeval_top: int = 50  #: highest-valued buffered designs re-evaluated per round
    reeval_episodes: int = 4  #: deterministic episodes per re-evaluated design
    bandits: int = 7  #: bandits in the population K
    bandit_window: int = 100  #: recent returns per arm that define its value

    # evaluation, checkpoints
    eval_every: int = 1  #: evaluate every this many iterations (and at the end)
    eval_episodes: int = 8  #: deterministic episodes per evaluation
    top_k: int = 5  #: buffered designs re-evaluated for the top-k scores
    checkpoint_every: int = 5  #: iterations between checkpoints (and at the end)
    keep_checkpoints: int = 3  #: newest checkpoints kept on disk
    torch_threads: int = 1  #: torch intra-op threads of this run

    # -- helpers -------------------------------------------------------------------------------
    @property
    def label(self) -> str:
        return f"fixed:{self.p:g}" if self.method == "fixed" else self.method

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "Config":
        if not isinstance(data, dict):
            raise ConfigError("config must be a JSON object")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown config keys: {', '.join(unknown)}")
        return cls(**data)

    def validate(self) -> "Config":
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}; choose one of: {', '.join(METHODS)}")
        if self.method == "fixed":
            if self.p is None:
                raise ConfigError("method 'fixed' needs p: pass --p P with P in [0, 1] (or --method fixed:P)")
            try:
                check_p(self.p)
            except ValueError as e:
                raise ConfigError(str(e)) from None
        elif self.p is not None:
            raise ConfigError(f"--p is only used by method 'fixed' (method is {self.method!r}); drop --p")
        positive = ["steps", "num_envs", "batch_size", "restart_min", "workers", "epochs", "minibatch", "buffer_size", "bandits",
                    "bandit_window", "reeval_top", "reeval_episodes", "eval_every", "eval_episodes", "top_k", "checkpoint_every",
                    "keep_checkpoints", "torch_threads"]
        for name in positive:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name} must be a positive integer (got {v!r})")
        if not isinstance(self.reeval_every, int) or isinstance(self.reeval_every, bool) or self.reeval_every < 0:
            raise ConfigError(f"reeval_every must be a non-negative integer, 0 to turn re-evaluation off "
                              f"(got {self.reeval_every!r})")
        if self.design is not None and not isinstance(self.design, (dict, list)):
            raise ConfigError(f"design must be a design in the task's JSON form, as in a run's designs/best_1.json "
                              f"(got {type(self.design).__name__})")
        for name in ["gamma", "lam"]:
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1] (got {v})")
        for name in ["lr", "critic_lr", "clip", "max_grad_norm", "buffer_temperature"]:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0 (got {getattr(self, name)})")
        if not 0.0 < self.buffer_ema <= 1.0:
            raise ConfigError(f"buffer_ema must be in (0, 1] (got {self.buffer_ema})")
        if self.vf_coef < 0 or self.ent_coef < 0:
            raise ConfigError("vf_coef and ent_coef must be >= 0")
        if not self.hidden or any((not isinstance(h, int)) or h < 1 for h in self.hidden):
            raise ConfigError(f"hidden must be a non-empty list of positive widths (got {self.hidden!r})")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer (got {self.seed!r})")
        return self


def _coerce(name: str, text: str, current: Any) -> Any:
    """Parse ``text`` for config field ``name`` (JSON first, so lists/null/numbers work)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if isinstance(current, bool) or isinstance(value, bool):
        return value
    if isinstance(current, float) and isinstance(value, int):
        return float(value)
    return value


def apply_overrides(cfg: Config, pairs: list[str]) -> Config:
    """Apply ``key=value`` strings; ``task.key=value`` sets a task argument."""
    names = {f.name: f for f in dataclasses.fields(Config)}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise ConfigError(f"--set expects key=value (got {pair!r})")
        key = key.strip()
        if key.startswith("task."):
            try:
                cfg.task_args[key[5:]] = json.loads(text)
            except json.JSONDecodeError:
                cfg.task_args[key[5:]] = text
            continue
        if key not in names or key in ("task", "method", "p", "seed", "steps", "task_args", "design"):
            settable = sorted(set(names) - {"task", "method", "p", "seed", "steps", "task_args", "design"})
            raise ConfigError(f"cannot --set {key!r}; settable keys: {', '.join(settable)} (and task.<arg>)")
        setattr(cfg, key, _coerce(key, text, getattr(cfg, key)))
    return cfg


def resolve(task_defaults: dict[str, Any], user: dict[str, Any], overrides: list[str] = ()) -> Config:
    """Defaults < task presets < user values < ``key=value`` overrides, validated."""
    cfg = Config()
    names = {f.name for f in dataclasses.fields(Config)}
    for source in (task_defaults, user):
        for k, v in source.items():
            if k not in names:
                raise ConfigError(f"unknown config key {k!r}")
            setattr(cfg, k, dict(v) if k == "task_args" else v)
    return apply_overrides(cfg, list(overrides)).validate()
