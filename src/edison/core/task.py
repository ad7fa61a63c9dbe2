"""The design-task interface: everything a design problem provides to edison.

A design problem has two stages, both learned from one trajectory:

1. **Design stage** — ``design_steps`` steps. Each step the design policy sees
   ``design_observe(designs, t)`` and returns one action per design; the task applies it with
   ``design_apply``. Design actions *modify* a design (and include a no-op), so the same policy
   designs from scratch (starting at ``null_design()``) and refines a design taken from the
   design buffer.
2. **Control stage** — the finished design is operated in a vectorised control environment
   (:class:`ControlEnv`) until the episode terminates or is truncated.

Observations are *batched dicts of numpy arrays* (:data:`Obs`): every array has the batch as its
leading dimension. The policy, which the task builds with ``make_policy``, is the only consumer
that needs to know what the keys mean; the core only concatenates and indexes them.

The core never imports a task; tasks import this module. See ``docs/tasks.md`` for a worked
example and ``examples/`` for a complete small task.
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, Hashable, Mapping, Protocol, Sequence

import numpy as np

from edison.core.checks import check_int  # noqa: F401  (tasks check their arguments with it)

Obs = dict[str, np.ndarray]
"""A batch of observations: arrays that share their leading (batch) dimension."""

Design = Any
"""A design. Any Python object the task understands; it must round-trip through
``design_to_json`` / ``design_from_json`` and must not be mutated in place by the task."""


class DesignError(ValueError):
    """Raised by a task for a design (or design file) it cannot accept; the message says why."""


class RenderError(RuntimeError):
    """Raised by :meth:`ControlEnv.render` for a slot it cannot draw (its design has nothing to
    show, say); the message says why. Other slots and later episodes may still be drawn."""


class RenderUnavailable(RenderError):
    """Raised by :meth:`ControlEnv.render` where nothing can be drawn in this process (no OpenGL,
    say); the message says why and what to change. A caller should not ask again."""


@dataclass
class StepResult:
    """What :meth:`ControlEnv.step` returns for the stepped envs (arrays of the stepped batch)."""

    reward: np.ndarray  # float64 [B]
    terminated: np.ndarray  # bool [B]: a true end of the episode (no bootstrapping)
    truncated: np.ndarray  # bool [B]: cut by a time limit (bootstrap from the final observation)
    info: dict[str, np.ndarray] = field(default_factory=dict)  # named reward terms etc., each [B]


class ControlEnv(ABC):
    """A vectorised control environment with ``num_envs`` independent slots.

    Every slot holds its own design. The rollout resets chosen slots with a design and a seed,
    then steps any subset of slots; there is no automatic reset. All randomness of a slot comes
    from the seed given at its reset, so trajectories are reproducible.
    """

    num_envs: int

    @abstractmethod
    def reset(self, slots: np.ndarray, designs: Sequence[Design], seeds: Sequence[int]) -> None:
        """Start a new episode in each slot of ``slots`` with the matching design and seed."""

    @abstractmethod
    def observe(self, slots: np.ndarray) -> Obs:
        """Observations of the given slots (also valid right after a slot's episode ended)."""

    @abstractmethod
    def step(self, slots: np.ndarray, actions: np.ndarray) -> StepResult:
        """Apply one action per slot in ``slots`` (``actions[i]`` goes to ``slots[i]``)."""

    # -- pictures (optional) ------------------------------------------------------------------
    #: ``(width, height)`` a caller would like :meth:`render`'s frames to have, or ``None`` for the
    #: env's own size; ``edison show`` sets it from its ``size``. An env whose pictures have a size
    #: of their own (a board drawn cell by cell, say) may ignore it.
    render_size: tuple[int, int] | None = None

    #: Whether :meth:`render` right after :meth:`reset` is a picture of the slot's design (a robot
    #: in its start pose, say). ``edison show`` then draws its design pictures that way, at
    #: :attr:`render_size`; otherwise with the task's :meth:`DesignTask.render_design`.
    picture_at_reset: bool = False

    def render(self, slot: int) -> np.ndarray:
        """A picture of slot ``slot`` as it is now: ``uint8 [H, W, 3]``, the same size for every
        frame of an episode. ``edison show`` calls it after every control step of the episode it
        animates (one frame per step) and adds the step, the return so far and a progress bar.

        Optional: the base raises ``NotImplementedError`` (no frames; ``edison show`` then writes
        the design pictures only). Raise :class:`RenderError` for a slot that cannot be drawn and
        :class:`RenderUnavailable` where nothing can be drawn in this process."""
        cls = type(self)
        raise NotImplementedError(
            f"{cls.__module__}.{cls.__qualname__} has no frame renderer: a task's control env draws its frames "
            f"with render(self, slot) -> uint8 [H, W, 3] (see 'Pictures and animations' in docs/tasks.md)"
        )


class Policy(Protocol):
    """What the core needs of a policy (design heads, control heads and critic together).

    ``stage`` is ``"control"`` or a design stage named by :meth:`DesignTask.design_stage`
    (``"design"`` by default). Implementations are ``torch.nn.Module``\\ s.
    """

    def act(self, stage: str, obs: Obs, deterministic: bool, generator: Any) -> tuple[np.ndarray, np.ndarray]:
        """Sample (or take the mode of) actions: returns ``(actions, log_prob)``."""

    def value(self, stage: str, obs: Obs) -> np.ndarray:
        """Critic values of a batch of observations (the rollout asks for them once per batch,
        over all the batch's observations of a stage, in chunks)."""

    def evaluate(self, stage: str, obs: Mapping[str, Any], actions: Any) -> tuple[Any, Any, Any]:
        """Torch tensors ``(log_prob, entropy, value)`` for given observations and actions."""

    def actor_parameters(self) -> list:
        """Parameters of the design and control actors (one optimiser group)."""

    def critic_parameters(self) -> list:
        """Parameters of the critic(s) (a second optimiser group, with its own learning rate)."""

    # Optional: ``update_normalizers(stage, obs)``. If a policy has it, the trainer calls it once
    # per stage with the whole batch's observations after each PPO update (running statistics
    # that change only between updates keep the PPO ratio exactly 1 at an update's start).


class DesignTask(ABC):
    """A design problem. Subclass it, or write any object with these members."""

    name: str = "task"
    design_steps: int = 1
    #: Default training settings for this task (overridable by the user), e.g. ``{"gamma": 0.99}``.
    train_defaults: dict[str, Any] = {}

    # -- designs ---------------------------------------------------------------------------
    @abstractmethod
    def null_design(self) -> Design:
        """The design that "design from scratch" starts from."""

    @abstractmethod
    def design_key(self, design: Design) -> Hashable:
        """Canonical key: two designs with the same key are the same design to the buffer."""

    @abstractmethod
    def design_observe(self, designs: Sequence[Design], step: int) -> Obs:
        """Design-stage observations of a batch of designs at design step ``step``."""

    @abstractmethod
    def design_apply(self, designs: Sequence[Design], step: int, actions: np.ndarray) -> list[Design]:
        """Apply one design action per design; returns new designs (inputs untouched)."""

    def is_finished(self, design: Design) -> bool:
        """Whether the control stage can run ``design``. True by default; False for a design that
        the design stage has yet to build, such as a null design of empty blocks. Such a design
        may sit in the buffer as a starting point, but is never ranked or evaluated."""
        return True

    def design_stage(self, step: int) -> str:
        """The policy stage acting at design step ``step``: ``"design"`` unless the task's design
        steps differ in kind (a robot's skeleton steps and attribute steps, say), in which case it
        names them apart. Each stage gets its own stored observations and actions, so their
        shapes may differ; the policy's ``act``/``evaluate`` receive the name."""
        return "design"

    # -- control ---------------------------------------------------------------------------
    @abstractmethod
    def make_control_env(self, num_envs: int, suite: str = "train") -> ControlEnv:
        """A vectorised control environment with ``num_envs`` slots. ``suite`` is ``"train"``
        during training or one of :meth:`eval_suites` during evaluation."""

    # -- policies ----------------------------------------------------------------------------
    @abstractmethod
    def make_policy(self, hidden: Sequence[int], seed: int) -> Policy:
        """The policy (design + control heads and critics) suited to this task's observations."""

    # -- files and pictures ------------------------------------------------------------------
    @abstractmethod
    def design_to_json(self, design: Design) -> Any:
        """A JSON-serialisable form of the design."""

    @abstractmethod
    def design_from_json(self, data: Any) -> Design:
        """Inverse of :meth:`design_to_json`; raises :class:`DesignError` on bad input."""

    @abstractmethod
    def render_design(self, design: Design) -> np.ndarray:
        """A picture of the design: ``uint8`` array ``[H, W, 3]``."""

    def describe_design(self, design: Design) -> str:
        """A short human-readable description (used in reports)."""
        return str(self.design_key(design))

    # -- evaluation ---------------------------------------------------------------------------
    def eval_suites(self) -> list[str]:
        """Names of the evaluation conditions, headline first. Each is passed to
        :meth:`make_control_env` as ``suite``; tasks with held-out conditions (targets never seen
        in training, say) list them after the headline one."""
        return ["eval"]


def read_design_file(task: DesignTask, path: Any) -> Design:
    """A design file: the JSON a run writes in ``designs/`` (``{"design": ...}``) or the bare
    design. Raises :class:`DesignError` (one line, naming the file) when it cannot be used."""
    from edison.core.jsonfile import read_json

    data = read_json(path, "design file", DesignError)
    if isinstance(data, dict) and "design" in data:
        data = data["design"]
    try:
        return task.design_from_json(data)
    except (DesignError, OverflowError, RecursionError) as e:
        raise DesignError(f"design file {path}: {e}") from None
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise DesignError(f"design file {path} is not a {task.name} design ({type(e).__name__}: {e})") from None


def task_stages(task: DesignTask) -> tuple[str, ...]:
    """The task's policy stages in trajectory order: its design stages, then ``"control"``."""
    names: list[str] = []
    for t in range(task.design_steps):
        name = task.design_stage(t)
        if name == "control":
            raise ValueError("a design stage cannot be named 'control'")
        if name not in names:
            names.append(name)
    return (*names, "control")


TaskFactory = Callable[..., DesignTask]
_REGISTRY: dict[str, TaskFactory] = {}

ENTRY_POINT_GROUP = "edison.tasks"
"""Python entry-point group through which installed packages offer tasks (name = factory)."""


def register_task(name: str, factory: TaskFactory) -> None:
    """Make a task available under ``name`` in this process (the CLI, and workers that run in
    this process). Worker processes, sweeps and Ray workers start fresh: a task they must build
    is found through an entry point of group ``edison.tasks`` or an import path instead."""
    if not name or not name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"task name {name!r} must be alphanumeric (with - or _)")
    _REGISTRY[name] = factory


def _entry_points() -> dict[str, Any]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def task_names() -> list[str]:
    """Tasks known by name: registered in this process, or installed as entry points."""
    return sorted(set(_REGISTRY) | set(_entry_points()))


def _import_path(spec: str) -> TaskFactory:
    import importlib

    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"task {spec!r}: an import path is written package.module:Class")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as e:
        raise ValueError(f"task {spec!r}: cannot import {module!r} ({e})") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"task {spec!r}: {module!r} has no {attr!r}") from None
    if not callable(obj):
        raise ValueError(f"task {spec!r}: {attr!r} is not a class or function")
    return obj


def _unknown(name: str) -> ValueError:
    return ValueError(f"unknown task {name!r}; known: {', '.join(task_names()) or 'none'}. A task of your own: "
                      f"install it with an entry point in group {ENTRY_POINT_GROUP!r}, or name it as "
                      f"package.module:Class")


def task_factory(name: str, portable: bool = False) -> TaskFactory:
    """The factory behind a task name: an import path ``package.module:Class``, a task
    registered in this process, or an installed entry point (in that order). ``portable``: only
    what a fresh process finds as well (import paths and entry points, not registrations)."""
    if ":" in name:
        return _import_path(name)
    if not portable and name in _REGISTRY:
        return _REGISTRY[name]
    ep = _entry_points().get(name)
    if ep is not None:
        try:
            return ep.load()
        except Exception as e:  # a broken plug-in must say which
            raise ValueError(f"task {name!r}: its entry point {ep.value!r} failed to load: {e}") from None
    if portable and name in _REGISTRY:
        raise ValueError(f"task {name!r} is registered in this process only (register_task), so worker processes "
                         f"cannot build it: install it with an entry point in group {ENTRY_POINT_GROUP!r}, name it "
                         f"as package.module:Class, or run the workers in this process (backend inline)")
    raise _unknown(name)


def task_arguments(factory: TaskFactory) -> list[str] | None:
    """The keyword arguments a task factory takes, from its constructor's signature (following
    ``**kwargs`` up to the base class that names them); None if it takes any. A factory that
    stands in for a class (``factory.task_class()`` returns it) is read as that class."""
    if callable(getattr(factory, "task_class", None)):
        factory = factory.task_class()
    if isinstance(factory, type):
        functions = [(c.__init__, True) for c in factory.__mro__ if "__init__" in vars(c)]
    else:
        functions = [(factory, False)]
    names: list[str] = []
    for fn, method in functions:
        try:
            params = list(inspect.signature(fn).parameters.values())[1 if method else 0:]
        except (TypeError, ValueError):
            return None
        names += [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
                  and p.name not in names]
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            return names
    return None


def make_task(name: str, **kwargs: Any) -> DesignTask:
    """Build a task by name (see :func:`task_factory`); unknown names and bad arguments raise
    ``ValueError`` with a message that says what to change (an unknown argument by name, with the
    task's arguments)."""
    return _build(task_factory(name), name, kwargs)


def _build(factory: TaskFactory, name: str, kwargs: dict[str, Any]) -> DesignTask:
    known = task_arguments(factory)
    unknown = [k for k in kwargs if known is not None and k not in known]
    if unknown:
        raise ValueError(f"bad arguments for task {name!r}: unknown {', '.join(map(repr, unknown))}; "
                         f"its arguments are: {', '.join(known) or '(none)'}")
    try:
        task = factory(**kwargs)
    except TypeError as err:
        raise ValueError(f"bad arguments for task {name!r}: {err}") from err
    if not isinstance(task, DesignTask):
        raise ValueError(f"task {name!r} built a {type(task).__name__}, not an edison DesignTask")
    return task


def _signature(task: DesignTask) -> dict[str, Any]:
    """The task's plain settings (numbers, strings, tuples of them), to compare two builds."""
    plain = (int, float, str, bool, type(None))
    out = {}
    for k, v in vars(task).items():
        if isinstance(v, plain) or (isinstance(v, tuple) and len(v) <= 64 and all(isinstance(x, plain) for x in v)):
            out[k] = v
    return out


def check_portable(name: str, kwargs: dict[str, Any], task: DesignTask | None = None) -> None:
    """Raise ``ValueError`` unless a fresh worker process builds the same task from
    ``(name, kwargs)`` as the driver has (``task``: the object the run was given)."""
    built = _build(task_factory(name, portable=True), name, kwargs)
    if task is None:
        return
    if type(built) is not type(task):
        raise ValueError(f"the run was given a {type(task).__name__} task, but worker processes would build a "
                         f"{type(built).__name__} from task {name!r}: give the task's own name or import path")
    mine, theirs = _signature(task), _signature(built)
    diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
    if diff:
        shown = ", ".join(f"{k}={mine.get(k)!r} here, {theirs.get(k)!r} there" for k in diff[:4])
        raise ValueError(f"worker processes would build task {name!r} with other settings ({shown}): pass the task's "
                         f"arguments in the config's task_args, not only to its constructor")
