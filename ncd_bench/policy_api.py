"""The policy API: what a grasp policy is, what it may use, and how one is found by name.

A policy maps an :class:`~ncd_bench.observation.Observation` (fused cloud with normals, depth
views, cameras) to a ranked :class:`~ncd_bench.grasp.GraspBatch`, best first. Policies never see
the ground truth: :attr:`PlanContext.scene` holds the simulated scene only for a policy that
declares ``privileged = True`` (the built-in oracles: ``label-oracle``, which ranks ground-truth
labels, and ``sim-oracle``, which tries those in a copy of the simulation first,
:mod:`ncd_bench.sim_oracle`); any other finds a :class:`WithheldScene` there, which raises
:class:`~ncd_bench.exceptions.PrivilegedAccessError` on use. Runners build the context with
:func:`plan_context`, and reports mark privileged policies' rows.

Policies are found by name (:func:`make_policy`), three ways:

* the built-ins, named in one table, :data:`BUILTIN_POLICIES`: each name maps to the import path
  of its zero-argument factory (``"module:attribute"``), imported on first use as an entry point
  is. This module knows the names, not the code: it imports no policy, no model and no MuJoCo,
  so the runners, the env and a remote detector's process depend on it alone. Name prefixes
  (:data:`POLICY_PREFIXES`, ``remote:HOST:PORT``) resolve the same way, to a parser of the name;
* other packages' policies, through the ``ncd_bench.policies`` entry-point group
  (:data:`ENTRY_POINT_GROUP`; the value is a zero-argument factory returning a :class:`Policy`),
  so learned policies plug into the runner and the env without touching them;
* policies registered at run time with :func:`register_policy` (scripts, tests).

``NAME@WEIGHTS`` is the policy ``NAME`` with another weight file, for any built-in (or
registered) policy that is a dataclass with a ``weights`` field (the learned ones). A renamed
built-in keeps its old name as a deprecated alias for one version (:data:`DEPRECATED_NAMES`).

:mod:`ncd_bench.policies` (the classical policies) re-exports these names, so
``from ncd_bench.policies import make_policy, PlanContext`` keeps working.
"""

from __future__ import annotations

import dataclasses
import importlib
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, NoReturn, Protocol, runtime_checkable

import numpy as np

from ncd_bench.exceptions import NcdBenchError, PrivilegedAccessError
from ncd_bench.grasp import GraspBatch
from ncd_bench.observation import Observation
from ncd_bench.table import TABLE_TOP_Z

__all__ = [
    "BUILTIN_POLICIES",
    "DEPRECATED_NAMES",
    "ENTRY_POINT_GROUP",
    "POLICY_PREFIXES",
    "PlanContext",
    "Policy",
    "PolicyFactory",
    "WithheldScene",
    "available_policies",
    "is_privileged",
    "make_policy",
    "plan_context",
    "policy_identity",
    "register_policy",
]

#: The built-in policies: name -> ``"module:attribute"`` of a zero-argument factory returning
#: the policy (a class or a function), imported on first use. The one list of built-ins:
#: :func:`available_policies` and :func:`make_policy` read it, and the layers contract
#: (``pyproject.toml``) keeps this module from importing what it names.
BUILTIN_POLICIES: dict[str, str] = {
    # classical (ncd_bench.policies)
    "random": "ncd_bench.policies:RandomPolicy",
    "antipodal": "ncd_bench.policies:AntipodalPolicy",
    "label-oracle": "ncd_bench.policies:LabelOraclePolicy",
    # label-oracle's grasps tried in a copy of the simulation (runs the executor)
    "sim-oracle": "ncd_bench.sim_oracle:SimOraclePolicy",
    # learned (ncd_bench.models.policy; load torch weights)
    "ncd": "ncd_bench.models.policy:ncd_policy",
    "ncd-refine": "ncd_bench.models.policy:ncd_refine_policy",
    "ncd-housing": "ncd_bench.models.policy:ncd_housing_policy",
    "ncd-body": "ncd_bench.models.policy:ncd_body_policy",
    "ncd-evidence": "ncd_bench.models.policy:ncd_evidence_policy",
    "grasp-only": "ncd_bench.models.policy:grasp_only_policy",
    "grasp-only-housing": "ncd_bench.models.policy:grasp_only_housing_policy",
}
#: Name prefixes -> ``"module:attribute"`` of a function building the policy from the whole
#: name: ``remote:HOST:PORT[?timeout=SECONDS&retries=N&depth=0]`` is a detector served from
#: another process (:mod:`ncd_bench.remote`).
POLICY_PREFIXES: dict[str, str] = {"remote:": "ncd_bench.remote.client:parse_remote_name"}
#: Entry-point group through which other packages register policies.
ENTRY_POINT_GROUP = "ncd_bench.policies"
#: Former names of built-in policies -> their names now (a documented deprecation, not a file
#: format): :func:`make_policy` still builds them, with a :class:`FutureWarning`, for one
#: version; they are not listed by :func:`available_policies`.
DEPRECATED_NAMES = {"oracle": "label-oracle"}


@dataclass(frozen=True)
class PlanContext:
    """What a policy may use besides the observation.

    Attributes:
        rng: The policy's random generator (seeded by the runner, so runs are reproducible).
        scene: The simulated scene (ground truth) for a privileged policy; a
            :class:`WithheldScene` for any other (:func:`plan_context`); None where there is
            no scene.
        table_z: Height of the table top [m].
        failed: The grasps this scene's earlier attempts executed without lifting anything
            (the robot knows which of its tries failed; none before the first).
        ids: Where the plan is asked for, for a policy that logs or serves it elsewhere
            (:mod:`ncd_bench.remote`): ``task``, ``scene`` (index), ``seed``, ``attempt`` and
            ``rng_seed``, the entropy ``rng`` was made from. Empty outside a runner.
    """

    rng: np.random.Generator
    scene: object | None = None
    table_z: float = TABLE_TOP_Z
    failed: GraspBatch = field(default_factory=lambda: GraspBatch.concatenate([]))
    ids: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Policy(Protocol):
    """A grasp policy: ``plan(observation, context) -> GraspBatch`` ranked best first.

    A policy that reads the simulated scene (``context.scene``) declares it with a class
    attribute ``privileged = True`` (:func:`is_privileged`; left out, it is False): only then do
    the runners hand it the scene, and reports mark its rows. It is no member of this protocol,
    so policies written before it still pass ``isinstance(policy, Policy)``.
    """

    name: str

    def plan(self, observation: Observation, context: PlanContext) -> GraspBatch: ...


class WithheldScene:
    """What :attr:`PlanContext.scene` holds for a policy that is not privileged.

    Any use (an attribute, its truth value, a comparison, iteration, indexing, a call) raises
    :class:`~ncd_bench.exceptions.PrivilegedAccessError` naming the policy, so a policy that
    reads the ground truth by mistake fails on its first plan rather than scoring what it could
    not on a robot. It is not None, so ``if context.scene is not None: ...`` fails loudly too
    instead of quietly taking another branch. A guard against accidents, not a sandbox.
    """

    __slots__ = ("policy_name",)

    def __init__(self, policy_name: str) -> None:
        self.policy_name = policy_name

    def _refuse(self, use: str) -> NoReturn:
        raise PrivilegedAccessError(
            f"policy '{self.policy_name}' used PlanContext.scene ({use}): the simulated scene is "
            "ground truth, handed only to a privileged policy. To use it, declare the class "
            "attribute `privileged = True` on the policy (reports then mark its rows privileged)"
        )

    def __repr__(self) -> str:  # what a traceback or a log shows; tells nothing of the scene
        return f"WithheldScene(policy_name={self.policy_name!r})"

    def __getattr__(self, name: str) -> NoReturn:
        # Python's protocol probes (copy, pickle, numpy) look up dunders that a Scene lacks
        # too: they find nothing, as on any object. A Scene's own attributes are plain names.
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)
        self._refuse(f"attribute '{name}'")

    def __bool__(self) -> NoReturn:
        self._refuse("truth value")

    def __eq__(self, other: object) -> NoReturn:  # `context.scene == None` must not pass quietly
        self._refuse("comparison")

    # hashing says nothing of the scene (and __eq__ above would otherwise unset it)
    __hash__ = object.__hash__

    def __len__(self) -> NoReturn:
        self._refuse("len")

    def __iter__(self) -> NoReturn:
        self._refuse("iteration")

    def __contains__(self, item: object) -> NoReturn:
        self._refuse("'in'")

    def __getitem__(self, key: object) -> NoReturn:
        self._refuse("indexing")

    def __call__(self, *args: object, **kwargs: object) -> NoReturn:
        self._refuse("call")


def is_privileged(policy: Policy) -> bool:
    """Whether ``policy`` declares that it reads the ground truth (its ``privileged``
    attribute; a policy without one is not privileged).

    Raises:
        NcdBenchError: ``privileged`` is not a bool (say, the string ``"no"``, which is truthy).
    """
    privileged = getattr(policy, "privileged", False)
    if not isinstance(privileged, bool):
        raise NcdBenchError(
            f"policy '{policy.name}': privileged must be True or False, got {privileged!r}"
        )
    return privileged


def plan_context(
    policy: Policy,
    scene: object,
    rng: np.random.Generator,
    failed: Sequence[GraspBatch] = (),
    ids: dict[str, Any] | None = None,
) -> PlanContext:
    """The context a runner hands ``policy`` in ``scene``: the scene itself if the policy is
    privileged (:func:`is_privileged`), else a :class:`WithheldScene`. ``failed``: the grasps of
    this scene's earlier attempts that lifted nothing; ``ids``: :attr:`PlanContext.ids`."""
    return PlanContext(
        rng=rng,
        scene=scene if is_privileged(policy) else WithheldScene(policy.name),
        failed=GraspBatch.concatenate(list(failed)),
        ids=dict(ids or {}),
    )


PolicyFactory = Callable[[], Policy]
#: Policies registered at run time (:func:`register_policy`); they take precedence over the
#: built-ins of the same name.
_REGISTERED: dict[str, PolicyFactory] = {}


def register_policy(name: str) -> Callable[[PolicyFactory], PolicyFactory]:
    """Decorator registering a policy factory (a class or a zero-argument function) under
    ``name`` at run time, in this process: for scripts and tests. A package registers its
    policies through the entry-point group instead (:data:`ENTRY_POINT_GROUP`)."""

    def wrap(factory: PolicyFactory) -> PolicyFactory:
        _REGISTERED[name] = factory
        return factory

    return wrap


def _load(target: str) -> Any:
    """The object that ``"module:attribute"`` names, imported now."""
    module, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module), attribute)


def _factory(name: str) -> PolicyFactory | None:
    """The factory of a registered or built-in policy called ``name``; None: neither."""
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in BUILTIN_POLICIES:
        return _load(BUILTIN_POLICIES[name])
    return None


def available_policies() -> list[str]:
    """Names of every policy: the built-ins, those registered at run time and those registered
    through entry points."""
    names = set(BUILTIN_POLICIES) | set(_REGISTERED)
    names.update(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))
    return sorted(names)


def make_policy(name: str) -> Policy:
    """Build the policy called ``name``.

    ``NAME@PATH`` is the policy ``NAME`` (built-in or registered; a dataclass with a
    ``weights`` field, as the learned ones are) with the weights at ``PATH``: its other
    settings (ranking, refinement, housing check) stay. ``remote:HOST:PORT`` is a detector
    served from another process (:mod:`ncd_bench.remote`; options
    ``?timeout=SECONDS&retries=N&depth=0``).

    A deprecated name (:data:`DEPRECATED_NAMES`) builds the policy it was renamed to, with a
    :class:`FutureWarning` naming the new name.

    Raises:
        NcdBenchError: unknown name (the message lists the available ones), missing weights,
            weights for a policy that takes none.
    """
    if name in DEPRECATED_NAMES:
        new_name = DEPRECATED_NAMES[name]
        warnings.warn(
            f"policy '{name}' is deprecated and will be removed in the next version: it is "
            f"now '{new_name}'",
            FutureWarning,
            stacklevel=2,
        )
        return make_policy(new_name)
    factory = _factory(name)
    if factory is not None:
        return factory()
    for prefix, target in POLICY_PREFIXES.items():
        if name.startswith(prefix):
            return _load(target)(name)
    base, sep, weights = name.partition("@")
    base_factory = _factory(base) if sep else None
    if base_factory is not None:
        # "ncd@runs/ablation/model.pt": the base policy's settings, other weights
        policy = base_factory()
        if not dataclasses.is_dataclass(policy) or "weights" not in {
            f.name for f in dataclasses.fields(policy)
        }:
            raise NcdBenchError(f"policy '{name}': '{base}' takes no weights (NAME@WEIGHTS)")
        if not Path(weights).is_file():
            raise NcdBenchError(f"policy '{name}': no weights file {weights}")
        return dataclasses.replace(policy, name=name, weights=Path(weights))
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            return ep.load()()
    raise NcdBenchError(f"unknown policy '{name}'; available: {', '.join(available_policies())}")


def policy_identity(policy: Policy) -> dict[str, Any]:
    """What decides a policy's grasps, as JSON data (a benchmark folder resumes only with the
    same; :func:`ncd_bench.runner.run_benchmark`).

    A policy with an ``identity()`` method gives its own (the learned ones: the weights' hash and
    the inference settings); a dataclass policy gives its class and init fields; any other its
    class name.
    """
    identity = getattr(policy, "identity", None)
    if callable(identity):
        return identity()
    out: dict[str, Any] = {"class": type(policy).__name__}
    if dataclasses.is_dataclass(policy):
        for f in dataclasses.fields(policy):
            if f.init and f.name != "name":
                out[f.name] = _as_json(getattr(policy, f.name))
    return out


def _as_json(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _as_json(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): _as_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_as_json(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)
