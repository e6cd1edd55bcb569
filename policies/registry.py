"""The one list of policy kinds: what each is called, which network and checkpoint it loads, how it is built.

The CLI, evaluation, checkpoints and training all read it; adding a policy
means adding a row here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from drivers.errors import ConfigError

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"
# Smoothing (coverage) and alignment (IoU with a target); a learned policy has a checkpoint per task.
TASKS = ("smooth", "align")


@dataclass(frozen=True)
class PolicyKind:
    name: str
    network: str | None  # the checkpoint kind it loads (a key of NETWORKS), None for the baselines without one
    help: str
    simulated_only: bool = False  # needs the simulator's privileged access (composed in robot_app/)

    @property
    def default_checkpoint(self) -> Path | None:
        return None if self.network is None else CHECKPOINTS / f"{self.network}.pt"


POLICY_KINDS: tuple[PolicyKind, ...] = (
    PolicyKind("action_field", "action_field", "the action field, averaged over the image's mirrors (the default)"),
    PolicyKind("action_field_single", "action_field", "the action field's plain one-image pass (the paper's)"),
    PolicyKind("spatial_action_map", "spatial_action_map", "the baseline: a stack of rotated and scaled copies"),
    PolicyKind("heuristic", None, "pull the outline outwards where it is most drawn in"),
    PolicyKind("random", None, "a random garment pixel, direction and length"),
    PolicyKind("oracle", "action_field", "best of 16 pulls tried on the simulator (simulated cell only)",
               simulated_only=True),
    PolicyKind("oracle_expected", "action_field", "the oracle's 16 pulls ranked by the mean gain of 3 nudged copies "
               "each, executed as given: what knowing a pull's expected gain is worth (simulated cell only)",
               simulated_only=True),
)


@dataclass(frozen=True)
class NetworkKind:
    module: str
    class_name: str
    # One pass gives every pixel a pull (the action field): it trains on whole images, grouped by
    # scene, and its maps, rim outwardness and pull ranking are drawn every epoch. The
    # spatial action map scores a stack of rotated and scaled copies instead.
    pixel_field: bool


# Network kinds a checkpoint can hold, and the module and class that build them.
NETWORKS = {"action_field": NetworkKind("policies.network", "ActionFieldNet", pixel_field=True),
            "spatial_action_map": NetworkKind("policies.spatial_action_map", "SpatialActionMapNet", pixel_field=False)}


def policy_names() -> tuple[str, ...]:
    return tuple(k.name for k in POLICY_KINDS)


def policy_kind(name: str) -> PolicyKind:
    for kind in POLICY_KINDS:
        if kind.name == name:
            return kind
    raise ConfigError(f"unknown policy {name!r}; choose one of {', '.join(policy_names())}")


def learned(names) -> tuple[str, ...]:
    """Those of ``names`` that load a checkpoint of their own (not the simulator's oracle)."""
    return tuple(n for n in names if policy_kind(n).network is not None and not policy_kind(n).simulated_only)


def network_spec(kind: str) -> NetworkKind:
    if kind not in NETWORKS:
        raise ConfigError(f"unknown network kind {kind!r}; choose one of {', '.join(NETWORKS)}")
    return NETWORKS[kind]


def network_class(kind: str):
    import importlib

    spec = network_spec(kind)
    return getattr(importlib.import_module(spec.module), spec.class_name)


def network_kind_of(net) -> str:
    for kind in NETWORKS:
        if isinstance(net, network_class(kind)):
            return kind
    raise ConfigError(f"{type(net).__name__} is not a network robot-app can save")


def check_task(task: str) -> str:
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    return task


def task_checkpoint(name: str, task: str, any_target: bool = False) -> Path | None:
    """The shipped checkpoint of policy ``name`` for ``task`` (None for the baselines without one);
    ``any_target``: the alignment model that takes its target as an input (``_align_any``)."""
    kind = policy_kind(name)
    if kind.network is None:
        return None
    if check_task(task) == "smooth":
        return CHECKPOINTS / f"{kind.network}.pt"
    return CHECKPOINTS / f"{kind.network}_align{'_any' if any_target else ''}.pt"


class FixedTargetPolicy:
    """A learned policy trained for one target (the paper's pose): it is told the target and keeps it."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.name = policy.name
        self.target = None

    def set_target(self, target_mask) -> None:
        self.target = target_mask

    def act(self, frame, mask, k: int = 5):
        return self.policy.act(frame, mask, k=k)

    def __getattr__(self, attr):  # backend, network, ... of the wrapped policy
        return getattr(self.policy, attr)


def for_alignment(policy):
    return policy if hasattr(policy, "set_target") else FixedTargetPolicy(policy)


# The policies whose pull lengths --pull-length-scale multiplies (smoothing only).
LENGTH_SCALED = ("action_field", "action_field_single", "heuristic")


def length_scale_for(name: str, scale: float) -> float:
    """``scale`` for a policy it applies to, 1 for the others (an evaluation runs several)."""
    return scale if name in LENGTH_SCALED else 1.0


def make_policy(name: str, seed: int = 0, checkpoint: Path | None = None, backend: str = "torch",
                task: str = "smooth", length_scale: float = 1.0):
    """A policy that needs nothing but its checkpoint (the oracle is composed with a simulated cell in robot_app/).

    ``length_scale`` multiplies the pull lengths of the action field and the heuristic (smoothing)."""
    kind = policy_kind(name)
    if kind.simulated_only:
        raise ConfigError(f"{name} needs the simulated cell; build it with robot_app.trial_setup.make_policy")
    if length_scale != 1.0 and (task == "align" or name not in LENGTH_SCALED):
        raise ConfigError(f"--pull-length-scale applies to the smoothing action field and heuristic, not to {name} "
                          f"({task})")
    if check_task(task) == "align":
        return _alignment_policy(name, seed, checkpoint, backend)
    weights = Path(checkpoint) if checkpoint else kind.default_checkpoint
    if name == "heuristic":
        from policies.heuristic import HeuristicPolicy

        return HeuristicPolicy(length_scale=length_scale)
    if name == "random":
        from policies.heuristic import RandomPolicy

        return RandomPolicy(seed)
    if kind.network == "action_field":
        from policies.action_field import ActionFieldPolicy

        policy = ActionFieldPolicy.from_checkpoint(weights, mirror_average=name == "action_field", backend=backend,
                                                   length_scale=length_scale)
        if policy.conditioned:
            raise ConfigError(f"{weights} is an alignment model that takes a target (target-conditioned); "
                              "use it with --task align")
        return policy
    from policies.spatial_action_map import load_sam_checkpoint

    return load_sam_checkpoint(weights, backend)


def _alignment_policy(name: str, seed: int, checkpoint: Path | None, backend: str):
    if name == "heuristic":
        from policies.align_heuristic import AlignHeuristicPolicy

        return AlignHeuristicPolicy()
    if name == "random":
        from policies.align_heuristic import AlignRandomPolicy

        return AlignRandomPolicy(seed)
    weights = Path(checkpoint) if checkpoint else task_checkpoint(name, "align")
    if not weights.exists():
        raise ConfigError(f"no alignment checkpoint for {name} at {weights}; train one (docs/alignment.md) "
                          "and pass it with --checkpoint, or use --policy heuristic")
    if policy_kind(name).network == "action_field":
        from policies.action_field import ActionFieldPolicy
        from policies.checkpoint import load_checkpoint

        net, _ = load_checkpoint(weights, kind="action_field")
        # A fixed-target model runs one image, not the mirror average: a left-right mirror turns the target
        # (neck to the right) into another one, so the mirrored field would pull towards a target the trial
        # does not have. A target-conditioned model sees the target mirrored with the image, so it averages
        # unless the one-image pass is asked for by name.
        mirror = net.config.target_input and name == "action_field"
        policy = ActionFieldPolicy(net, mirror_average=mirror, backend=backend, checkpoint=weights)
        policy.name = name
        return policy
    return for_alignment(make_policy(name, seed, weights, backend))
