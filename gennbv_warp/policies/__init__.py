"""NBV policies: the paper's baselines, a greedy reference and the learned actor-critic.

``make_policy(name, **kw)`` builds a baseline by name (``random``, ``random_hemisphere``, ``uniform_hemisphere``,
``greedy``); the learned policy comes from ``LearnedPolicy.from_checkpoint(path, device)``.
"""

from __future__ import annotations

from .base import NBVPolicy

BASELINES = ("random", "random_hemisphere", "uniform_hemisphere", "greedy")


def make_policy(name: str, **kw) -> NBVPolicy:
    """The baseline ``name`` (one of :data:`BASELINES`) built with its keyword arguments (e.g. ``seed``, ``views``,
    ``candidates``). Unknown keywords for that policy are ignored, so one set of command-line options serves all."""
    import inspect

    from .baselines import RandomHemispherePolicy, RandomPolicy, UniformHemispherePolicy
    from .greedy import GreedyPolicy

    classes = {
        "random": RandomPolicy,
        "random_hemisphere": RandomHemispherePolicy,
        "uniform_hemisphere": UniformHemispherePolicy,
        "greedy": GreedyPolicy,
    }
    if name not in classes:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(BASELINES)} or pass a checkpoint")
    cls = classes[name]
    params = inspect.signature(cls.__init__).parameters
    return cls(**{k: v for k, v in kw.items() if k in params})


__all__ = ["NBVPolicy", "BASELINES", "make_policy"]
