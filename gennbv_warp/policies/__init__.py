"""NBV policies: the paper's baselines, classical planners, a greedy reference and the learned actor-critic.

``make_policy(name, **kw)`` builds a baseline by name (:data:`BASELINES`); the learned policy comes from
``LearnedPolicy.from_checkpoint(path, device)``. A command line holding one shared option set picks each policy's
own options with :func:`policy_options`.
"""

from __future__ import annotations

from .base import NBVPolicy

BASELINES = ("random", "random_hemisphere", "uniform_hemisphere", "orbit", "info_gain", "greedy", "greedy_orbit")
ORBIT_FRAME_BASELINES = ("greedy_orbit",)  # their poses are moves of the orbit action frame (evaluated in it)
BLANKABLE = ("grid", "frames", "poses")  # the observation sources an input ablation blanks (learned.blank_observations)

# the command-line options each baseline takes (keyword names of its constructor)
CLI_OPTIONS = {
    "random": ("seed",),
    "random_hemisphere": ("seed", "radius", "standoff"),
    "uniform_hemisphere": ("views", "radius", "standoff"),
    "orbit": ("views", "standoff"),
    "info_gain": ("seed", "gain", "candidates", "travel_cost", "standoff"),
    "greedy": ("seed", "candidates"),
    "greedy_orbit": ("seed", "candidates"),
}


def _classes() -> dict:
    from .baselines import RandomHemispherePolicy, RandomPolicy, UniformHemispherePolicy
    from .greedy import GreedyPolicy, OrbitGreedyPolicy
    from .info_gain import InfoGainPolicy
    from .orbit import OrbitPolicy

    return {"random": RandomPolicy, "random_hemisphere": RandomHemispherePolicy,
            "uniform_hemisphere": UniformHemispherePolicy, "orbit": OrbitPolicy, "info_gain": InfoGainPolicy,
            "greedy": GreedyPolicy, "greedy_orbit": OrbitGreedyPolicy}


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


def _metres(low: float, strict: bool):
    """An argparse ``type``: a finite float above ``low`` (``strict``) or at least ``low``, else argparse's one-line
    error (exit code 2) before anything is loaded; NaN and infinity left the cameras standing still."""
    import argparse
    import math

    def parse(text: str) -> float:
        value = float(text)
        if not math.isfinite(value) or value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"{text}: must be a finite number {'>' if strict else '>='} {low:g}")
        return value
    return parse


def add_policy_args(parser) -> None:
    """The baselines' command-line options (``--hemisphere_radius --standoff --gain --travel_cost``), shared by
    ``play.py`` and ``python -m gennbv_warp.evaluate``; each defaults to the policy's own default."""
    parser.add_argument("--hemisphere_radius", type=_metres(0.0, strict=True), default=None, metavar="M",
                        help="fixed hemisphere radius (m) of random_hemisphere / uniform_hemisphere (default: per "
                             "scene, the smallest safe one; 9 = the paper's)")
    parser.add_argument("--standoff", type=_metres(0.0, strict=False), default=None, metavar="M",
                        help="metres beyond the collision radius that hemisphere, orbit and info_gain views and "
                             "moves keep from the mesh (default 0.5)")
    parser.add_argument("--gain", default=None, choices=["unobserved", "rear_side", "occlusion_aware"],
                        help="info_gain's gain (default occlusion_aware)")
    parser.add_argument("--travel_cost", type=_metres(0.0, strict=False), default=None,
                        help="info_gain: gain units subtracted per metre of travel (default 0)")


def cli_policy(name: str, args) -> NBVPolicy:
    """The baseline ``name`` built from a parsed command line (``seed``, ``views``, ``greedy_candidates`` and the
    options of :func:`add_policy_args`), each policy taking only its own options (:data:`CLI_OPTIONS`)."""
    shared = {"seed": args.seed, "views": args.views, "candidates": args.greedy_candidates,
              "radius": args.hemisphere_radius, "standoff": args.standoff, "gain": args.gain,
              "travel_cost": args.travel_cost}
    return make_policy(name, **policy_options(name, shared))


__all__ = ["NBVPolicy", "BASELINES", "ORBIT_FRAME_BASELINES", "CLI_OPTIONS", "make_policy", "policy_options",
           "add_policy_args", "cli_policy"]
