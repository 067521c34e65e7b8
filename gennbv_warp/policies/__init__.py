"""NBV policies: the paper's baselines, classical planners, a greedy reference and the learned actor-critic.

``make_policy(name, **kw)`` builds a baseline by name (:data:`BASELINES`); the learned policy comes from
``LearnedPolicy.from_checkpoint(path, device)``. A command line holding one shared option set picks each policy's
own options with :func:`policy_options`.
"""

from __future__ import annotations

from .base import NBVPolicy

BASELINES = ("random", "random_hemisphere", "uniform_hemisphere", "orbit", "info_gain", "greedy")

# the command-line options each baseline takes (keyword names of its constructor)
CLI_OPTIONS = {
    "random": ("seed",),
    "random_hemisphere": ("seed", "radius", "standoff"),
    "uniform_hemisphere": ("views", "radius", "standoff"),
    "orbit": ("views", "standoff"),
    "info_gain": ("seed", "gain", "candidates", "travel_cost", "standoff"),
    "greedy": ("seed", "candidates"),
}


def _classes() -> dict:
    from .baselines import RandomHemispherePolicy, RandomPolicy, UniformHemispherePolicy
    from .greedy import GreedyPolicy
    from .info_gain import InfoGainPolicy
    from .orbit import OrbitPolicy

    return {"random": RandomPolicy, "random_hemisphere": RandomHemispherePolicy,
            "uniform_hemisphere": UniformHemispherePolicy, "orbit": OrbitPolicy, "info_gain": InfoGainPolicy,
            "greedy": GreedyPolicy}


def make_policy(name: str, **kw) -> NBVPolicy:
    """The baseline ``name`` (one of :data:`BASELINES`) built with its keyword arguments (e.g. ``seed``, ``views``,
    ``candidates``). A keyword the policy does not take is an error."""
    import inspect

    classes = _classes()
    if name not in classes:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(BASELINES)} or pass a checkpoint")
    cls = classes[name]
    params = inspect.signature(cls.__init__).parameters
    unknown = sorted(k for k in kw if k not in params or k == "self")
    if unknown:
        raise TypeError(f"policy {name!r} takes no option {', '.join(unknown)}; it takes "
                        f"{', '.join(p for p in params if p != 'self')}")
    return cls(**kw)


def policy_options(name: str, options: dict) -> dict:
    """The entries of a command line's shared ``options`` that baseline ``name`` takes (:data:`CLI_OPTIONS`), with
    ``None`` values (an option left unset) dropped so that the policy's default applies."""
    if name not in CLI_OPTIONS:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(BASELINES)} or pass a checkpoint")
    return {k: options[k] for k in CLI_OPTIONS[name] if options.get(k) is not None}


__all__ = ["NBVPolicy", "BASELINES", "CLI_OPTIONS", "make_policy", "policy_options"]
