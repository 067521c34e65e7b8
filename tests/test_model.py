"""The multi-source actor-critic: structure, rsl-rl construction, ablations, and exports that keep the encoders."""

import logging
import math
import os
import subprocess
import sys
import warnings

import onnx
import pytest
import torch
from onnx.reference import ReferenceEvaluator
from rsl_rl.algorithms import PPO
from rsl_rl.models.mlp_model import _TorchMLPModel
from rsl_rl.utils import resolve_class
from tensordict import TensorDict

from gennbv_warp.cli import UsageError
from gennbv_warp.policies.model import (_ONNX_REGISTRY_LOGGER, MODEL_CLASS, ExportablePolicy, MultiSourceModel,
                                        export_policy)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

GAUSS = {"class_name": "GaussianDistribution", "init_std": 0.5, "std_type": "log"}


def make_obs(b=3, r=8, k=2, h=16, t=11, groups=("grid", "frames", "poses"), seed=0):
    g = torch.Generator().manual_seed(seed)
    shapes = {"grid": (4, r, r, r), "frames": (k, h, h), "poses": (t, 6)}
    return TensorDict({n: torch.rand(b, *shapes[n], generator=g) for n in groups}, batch_size=[b])


def actor(obs, **kw):
    groups = {"actor": list(obs.keys()), "critic": list(obs.keys())}
    return MultiSourceModel(obs, groups, "actor", 5, distribution_cfg=GAUSS, **kw)


def test_structure_matches_the_paper():
    obs = make_obs()
    m = actor(obs)
    assert sorted(m.cnns.keys()) == ["frames", "grid", "poses"]
    convs3 = [l for l in m.cnns["grid"].modules() if isinstance(l, torch.nn.Conv3d)]
    convs2 = [l for l in m.cnns["frames"].modules() if isinstance(l, torch.nn.Conv2d)]
    assert len(convs3) == 2 and len(convs2) == 2
    for g in obs.keys():
        assert m.cnns[g](obs[g]).shape == (3, 256)
    assert m.fuse[0].in_features == 3 * 256 and m.fuse[0].out_features == 256
    heads = [l for l in m.mlp if isinstance(l, torch.nn.Linear)]
    assert len(heads) == 3 and heads[-1].out_features == 5
    assert m(obs).shape == (3, 5)
    assert m.distribution.log_std_param.requires_grad  # learned log-std
    sample = m(obs, stochastic_output=True)
    torch.testing.assert_close(m.output_std, torch.full((3, 5), 0.5))
    assert sample.shape == (3, 5) and not torch.equal(sample, m(obs))


def test_ablations_build_only_present_encoders():
    for groups in (("grid",), ("frames", "poses"), ("poses",)):
        obs = make_obs(groups=groups)
        m = actor(obs)
        assert sorted(m.cnns.keys()) == sorted(groups)
        assert m.fuse[0].in_features == 256 * len(groups)
        assert m(obs).shape == (3, 5)


def test_rsl_rl_builds_actor_and_critic_from_the_class_name():
    obs = make_obs()

    class Env:
        num_envs, num_actions = 3, 5

    cfg = {
        "num_steps_per_env": 2,
        "obs_groups": {"actor": ["grid", "frames", "poses"], "critic": ["grid", "frames", "poses"]},
        "algorithm": {"class_name": "PPO", "num_mini_batches": 1, "num_learning_epochs": 1},
        "actor": {"class_name": MODEL_CLASS, "hidden_dims": [64, 64], "distribution_cfg": GAUSS},
        "critic": {"class_name": MODEL_CLASS, "hidden_dims": [64, 64]},
        "multi_gpu": None,
    }
    alg = PPO.construct_algorithm(obs, Env(), cfg, "cpu")
    assert isinstance(alg.actor, MultiSourceModel) and isinstance(alg.critic, MultiSourceModel)
    assert alg.critic(obs).shape == (3, 1) and alg.critic.distribution is None
    for _ in range(2):  # one rollout and one PPO update through rsl-rl's own code
        actions = alg.act(obs)
        alg.process_env_step(make_obs(seed=1), torch.rand(3), torch.zeros(3, dtype=torch.bool), {})
    assert actions.shape == (3, 5)
    alg.compute_returns(obs)
    before = [p.clone() for p in alg.actor.cnns.parameters()]
    losses = alg.update()
    assert set(losses) >= {"value", "surrogate", "entropy"}
    assert any(not torch.equal(a, b) for a, b in zip(before, alg.actor.cnns.parameters()))


def test_shared_encoders_are_optimized_once_and_the_critic_reuses_the_actor_embeddings():
    obs = make_obs()
    owner = actor(obs, hidden_dims=[32])
    groups = {"actor": list(obs.keys()), "critic": list(obs.keys())}
    critic = MultiSourceModel(obs, groups, "critic", 1, hidden_dims=[32], cnns=owner.cnns)
    shared = {id(p) for p in owner.cnns.parameters()}
    assert shared and not shared & {id(p) for p in critic.parameters()}  # each shared weight once in an optimizer
    assert {k for k in critic.state_dict() if k.startswith("cnns.")} == {f"cnns.{k}" for k in owner.cnns.state_dict()}

    # reference: the critic encoding the batch itself, on a model without handoff (same weights)
    plain = MultiSourceModel(obs, groups, "critic", 1, hidden_dims=[32])
    plain.load_state_dict(critic.state_dict())
    reference = plain(obs)
    (reference.sum() + owner(obs, stochastic_output=False).sum()).backward()
    ref_grads = [p.grad.clone() + q.grad for p, q in zip(owner.cnns.parameters(), plain.cnns.parameters())]
    owner.zero_grad()

    calls = []
    hook = owner.cnns["grid"].register_forward_hook(lambda *a: calls.append(1))
    mean = owner(obs, stochastic_output=False)
    value = critic(obs)  # same batch object right after the actor: no second encoding
    assert len(calls) == 1
    torch.testing.assert_close(value, reference)
    (value.sum() + mean.sum()).backward()
    for got, want in zip((p.grad for p in owner.cnns.parameters()), ref_grads):
        torch.testing.assert_close(got, want)  # both heads' gradients reach the shared encoders
    critic(obs)  # the handoff is used once: a second call encodes again
    critic(make_obs(seed=3))  # and another batch is always encoded
    with torch.no_grad():
        owner(obs)
    critic(obs)  # grad mode differs from the actor's call: encoded again
    assert len(calls) == 5  # actor, critic again, other batch, actor without grad, critic with grad
    hook.remove()


def test_exported_policy_keeps_the_encoders_and_matches_the_live_model(tmp_path):
    obs = make_obs(b=5)
    m = actor(obs).eval()
    with torch.no_grad():
        live = m(obs)
    # rsl-rl's inherited export copies only obs_normalizer + mlp: the encoders would be dropped
    inherited = set(_TorchMLPModel(m).state_dict())
    assert not any(k.startswith("cnns.") for k in inherited)
    exported = set(ExportablePolicy(m).state_dict())
    n_encoder = sum(1 for k in m.state_dict() if k.startswith("cnns."))
    assert sum(1 for k in exported if k.startswith("encoders.")) == n_encoder > 0
    paths = export_policy(m, str(tmp_path))
    inputs = [obs[g] for g in ExportablePolicy(m).input_names]
    jit = torch.jit.load(paths["jit"])
    torch.testing.assert_close(jit(inputs), live, rtol=1e-5, atol=1e-6)
    graph = onnx.load(paths["onnx"])
    assert [i.name for i in graph.graph.input] == ["grid", "frames", "poses"]
    try:
        import onnxruntime as ort

        run = ort.InferenceSession(paths["onnx"]).run
    except ImportError:
        run = ReferenceEvaluator(graph).run
    out = run(None, {g: obs[g].numpy() for g in ("grid", "frames", "poses")})[0]
    torch.testing.assert_close(torch.from_numpy(out), live, rtol=1e-4, atol=1e-5)
    # the runner's own TorchScript path (OnPolicyRunner.export_policy_to_jit scripts as_jit()) works too
    scripted = torch.jit.script(m.as_jit())
    torch.testing.assert_close(scripted(inputs), live, rtol=1e-5, atol=1e-6)


# what torch.onnx.export (dynamo, torch 2.13) says on every export without the filters of ``export_policy``
ONNX_NOISE = ("torchvision is not installed", "LeafSpec", "The axis name")


def test_export_keeps_the_onnx_exporters_harmless_notices_out_of_the_console(tmp_path):
    """As ``train.py --export`` does it, in a fresh interpreter (torch's logging handlers hold the stderr they found
    at import, and warnings show once a process): only what the caller prints reaches the console."""
    probe = (
        "import sys, torch\n"
        f"sys.path.insert(0, {os.path.join(ROOT, 'tests')!r})\n"
        "from test_model import actor, make_obs\n"
        "from gennbv_warp.policies.model import export_policy\n"
        f"paths = export_policy(actor(make_obs(b=2)).eval(), {str(tmp_path)!r})\n"
        "print('Exported', paths['jit'], paths['onnx'])\n"
    )
    env = dict(os.environ, PYTHONPATH=ROOT)
    env.pop("PYTHONWARNINGS", None)
    done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    assert done.stdout == f"Exported {tmp_path / 'policy.pt'} {tmp_path / 'policy.onnx'}\n"
    assert os.path.isfile(tmp_path / "policy.onnx")


def test_export_silences_only_its_own_notices_and_only_meanwhile(tmp_path):
    """The filters are the exporter's known messages, gone again afterwards: warnings and torch.onnx logging of the
    caller keep working."""
    registry_log = logging.getLogger(_ONNX_REGISTRY_LOGGER)
    filters_before, log_filters_before = list(warnings.filters), list(registry_log.filters)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        export_policy(actor(make_obs(b=2)).eval(), str(tmp_path))
    assert not [w for w in caught if any(n in str(w.message) for n in ONNX_NOISE)], [str(w.message) for w in caught]
    assert warnings.filters == filters_before and registry_log.filters == log_filters_before
    with pytest.warns(UserWarning, match="The axis name"):
        warnings.warn("# The axis name: batch will not be used", UserWarning)
    seen = []
    handler = logging.Handler()
    handler.emit = seen.append
    registry_log.addHandler(handler)
    try:
        registry_log.warning("torchvision is not installed. Skipping torchvision::nms")
    finally:
        registry_log.removeHandler(handler)
    assert len(seen) == 1


def test_bad_configurations_are_refused():
    obs = make_obs()
    groups = {"actor": ["grid"], "critic": ["grid"]}
    with pytest.raises(ValueError, match="obs_normalization"):
        MultiSourceModel(obs, groups, "actor", 5, obs_normalization=True)
    bad = TensorDict({"grid": torch.zeros(2, 1, 2, 3, 4, 5)}, batch_size=[2])
    with pytest.raises(ValueError, match="No encoder"):
        MultiSourceModel(bad, groups, "actor", 5)
    cls, cfg = resolve_class({"class_name": MODEL_CLASS, "embed_dim": 32})
    assert cls is MultiSourceModel and cls(obs, {"actor": ["grid"]}, "actor", 1, **cfg).fuse[0].out_features == 32


def test_channels_last_and_patch_kernels_keep_the_encoder_function():
    from gennbv_warp.policies.model import FrameEncoder, GridEncoder

    for cls, shape, kernels in ((GridEncoder, (4, 20, 20, 20), (2, 2)), (FrameEncoder, (2, 64, 64), (4, 2))):
        plain = cls(shape, kernels=kernels)
        convs = [m for m in plain.conv if isinstance(m, (torch.nn.Conv2d, torch.nn.Conv3d))]
        assert [c.kernel_size[0] for c in convs] == list(kernels) and all(c.padding[0] == 0 for c in convs)
        assert plain.linear[0].in_features == 32 * (5 ** 3 if cls is GridEncoder else 8 ** 2)  # same sizes as 3x3x3/8x8
        fast = cls(shape, kernels=kernels, channels_last=True)
        fast.load_state_dict(plain.state_dict())
        assert all(p.is_contiguous() for p in fast.parameters())  # collectives (broadcast, all-reduce) need this
        x = torch.rand(3, *shape)
        torch.testing.assert_close(fast(x), plain(x))
        torch.testing.assert_close(torch.jit.script(fast)(x), plain(x))


def test_a_third_grid_layer_brings_a_finer_grid_to_the_default_linear():
    import torch.nn.functional as F

    from gennbv_warp.policies.model import GridEncoder

    enc = GridEncoder((4, 40, 40, 40), channels=(16, 32, 32), kernels=(2, 2, 2))
    convs = [m for m in enc.conv if isinstance(m, torch.nn.Conv3d)]
    assert [c.stride[0] for c in convs] == [2, 2, 2] and [c.out_channels for c in convs] == [16, 32, 32]
    assert enc.linear[0].in_features == 32 * 5 ** 3  # the default encoder's on a 20^3 grid
    x = torch.rand(2, 4, 40, 40, 40)
    h = x
    for c in convs:  # the reference: each layer by hand, ELU between
        h = F.elu(F.conv3d(h, c.weight, c.bias, stride=2))
    torch.testing.assert_close(enc(x), F.elu(enc.linear[0](h.flatten(1))))
    with pytest.raises(ValueError, match="2 channel counts and 3 kernels: needs one of each a conv layer, 1 to 3"):
        GridEncoder((4, 40, 40, 40), channels=(16, 32), kernels=(2, 2, 2))


def test_bench_update_times_rollout_inference_and_the_ppo_update(tmp_path):
    import json

    from gennbv_warp import bench_update

    path = tmp_path / "update.json"
    assert bench_update.main(["--device", "cpu", "--num_envs", "4", "--steps", "2", "--iters", "1",
                              "--variants", "tf32,shared", "--json", str(path)]) == 0
    out = json.loads(path.read_text())
    assert out["num_envs"] == 4 and out["steps"] == 2 and [r["variant"] for r in out["rows"]] == ["tf32", "shared"]
    for r in out["rows"]:
        assert r["inference_s"] > 0 and r["update_s"] > 0
        assert set(r["losses"]) >= {"value", "surrogate", "entropy"}
        assert all(math.isfinite(v) for v in r["losses"].values())
    with pytest.raises(UsageError, match="--variants nope: no such variant"):
        bench_update.main(["--device", "cpu", "--variants", "nope"])


def test_bounded_gaussian_mean_stays_in_the_action_box():
    from gennbv_warp.tasks import RunnerCfg

    obs = make_obs()
    runner = RunnerCfg()
    runner.policy.bounded_mean = True
    cfg = runner.to_rsl(list(obs.keys()))
    assert cfg["actor"]["bounded_mean"] and "bounded_mean" not in cfg["critic"]
    m = MultiSourceModel(obs, cfg["obs_groups"], "actor", 5, hidden_dims=[32], bounded_mean=True,
                         distribution_cfg=cfg["actor"]["distribution_cfg"])
    plain = MultiSourceModel(obs, cfg["obs_groups"], "actor", 5, hidden_dims=[32], distribution_cfg=GAUSS)
    plain.load_state_dict(m.state_dict())  # same parameters: the Tanh has none
    with torch.no_grad():
        for p in list(m.mlp.parameters())[-2:]:
            p.mul_(100.0)  # a head far past the box
        plain.load_state_dict(m.state_dict())
        torch.testing.assert_close(m(obs), torch.tanh(plain(obs)))
    assert plain(obs).abs().max() > 1.5 and m(obs).abs().max() <= 1.0
    m.eval()
    torch.testing.assert_close(torch.jit.script(m.as_jit())([obs[g] for g in m.obs_groups]), m(obs))
    with pytest.raises(ValueError, match="GaussianDistribution"):
        MultiSourceModel(obs, cfg["obs_groups"], "actor", 5, bounded_mean=True,
                         distribution_cfg={"class_name": "BetaDistribution"})


def test_beta_actor_stays_in_the_action_box_and_in_float32_under_bf16_autocast():
    from gennbv_warp.tasks import RunnerCfg

    runner = RunnerCfg()
    runner.policy.distribution = "beta"
    obs = make_obs()
    cfg = runner.to_rsl(list(obs.keys()))
    assert cfg["actor"]["distribution_cfg"] == {"class_name": "BetaDistribution", "action_range": [-1.0, 1.0]}
    assert not cfg["actor"]["bounded_mean"]
    m = MultiSourceModel(obs, cfg["obs_groups"], "actor", 5, hidden_dims=[32], distribution_cfg=cfg["actor"][
        "distribution_cfg"])
    with torch.autocast("cpu", dtype=torch.bfloat16):  # as rsl-rl's PPO.update with use_mixed_precision
        assert m.mlp[-1](torch.ones(2, dtype=torch.bfloat16)).dtype == torch.float32
        samples = torch.stack([m(obs, stochastic_output=True) for _ in range(50)])
        log_prob = m.get_output_log_prob(samples[-1])
    assert samples.dtype == torch.float32 and log_prob.dtype == torch.float32
    assert samples.min() >= -1.0 and samples.max() <= 1.0 and samples.std() > 0.1
    ref = torch.distributions.Beta(*m.distribution.params).log_prob((samples[-1] + 1.0) / 2.0).sum(-1)
    torch.testing.assert_close(log_prob, ref - 5 * math.log(2.0))  # density on [-1, 1]: the Jacobian of x -> 2x - 1
    # the deterministic action is the Beta mean, in the box: alpha / (alpha + beta) rescaled to [-1, 1]
    m(obs, stochastic_output=True)
    alpha, beta = m.distribution.params
    torch.testing.assert_close(m(obs), alpha / (alpha + beta) * 2.0 - 1.0)
    m.eval()
    torch.testing.assert_close(torch.jit.script(m.as_jit())([obs[g] for g in m.obs_groups]), m(obs))
    gauss = RunnerCfg()
    gauss.policy.distribution = "gaussian"
    assert gauss.to_rsl(["grid"])["actor"]["distribution_cfg"]["class_name"] == "GaussianDistribution"
    gauss.policy.distribution = "tanh"
    with pytest.raises(ValueError, match="beta' or 'gaussian"):
        gauss.to_rsl(["grid"])


def test_std_cap_reaches_rsl_rl_and_clamps_the_std():
    from gennbv_warp.tasks import RunnerCfg, set_by_path

    runner = RunnerCfg()
    assert "std_range" not in runner.to_rsl(["grid"])["actor"]["distribution_cfg"]  # no cap by default
    set_by_path(runner, "policy.std_max", "0.3")
    dist = runner.to_rsl(["grid"])["actor"]["distribution_cfg"]
    assert dist["std_range"] == [1e-6, 0.3]
    obs = make_obs()
    m = MultiSourceModel(obs, {"actor": list(obs.keys())}, "actor", 5, hidden_dims=[32], distribution_cfg=dist)
    m(obs, stochastic_output=True)
    torch.testing.assert_close(m.output_std, torch.full((3, 5), 0.3))  # init_std 0.5, clamped to the cap
