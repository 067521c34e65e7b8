"""GenNBV's multi-source actor-critic as an rsl-rl model, and its exportable policy.

The observation groups of a model are encoded by shape, each into an ``embed_dim`` (256) vector:

- ``grid``   [B, C, R, R, R] (occupancy + voxel xyz): Conv3d x2 -> Linear(Flatten) (the paper's f^G),
- ``frames`` [B, K, H, W] (grey frames) or [B, 3 K, H, W] (RGB frames, ``observations.frames = "rgb"``): Conv2d x2
  -> Linear(Flatten) (f^S; its first conv takes the K or 3 K channels),
- ``poses``  [B, T, D] (pose history) or [B, D]:    MLP on the flattened history (the action embedding s^A).

The embeddings are concatenated and fused by a Linear into the 256-d state embedding s_t, which feeds the head MLP
(3 linear layers): the actor's head gives the parameters of the distribution over the 5 actions (rsl-rl's
``GaussianDistribution`` with a learned log-std, its mean optionally through tanh, or its ``BetaDistribution`` on
[-1, 1]), the critic's the value. The head's output is cast to float32, so that under PPO's bf16 autocast the
distribution (Beta sampling has no bf16 kernel) and the log-probabilities of the ratio stay in float32. Only the
groups present in the observations get an encoder, so the paper's Table 3 ablations are the same class with fewer
groups.

``MultiSourceModel`` follows rsl-rl 5.5's model interface (``MLPModel``), so ``OnPolicyRunner`` + ``PPO`` build it
from ``{"class_name": "gennbv_warp.policies.model:MultiSourceModel", ...}``. rsl-rl's own export wrappers only copy
``obs_normalizer`` + ``mlp`` and would silently drop the encoders; ``as_jit`` / ``as_onnx`` here return
``ExportablePolicy`` (encoders + fusion + actor mean), so ``OnPolicyRunner.export_policy_to_jit/onnx`` and
``export_policy`` below export the whole network.
"""

import contextlib
import copy
import logging
import os
import warnings
from typing import List

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP
from rsl_rl.modules.distribution import GaussianDistribution
from rsl_rl.utils import resolve_nn_activation
from tensordict import TensorDict

MODEL_CLASS = "gennbv_warp.policies.model:MultiSourceModel"


def _out_dim(module: nn.Module, shape: tuple[int, ...]) -> int:
    """Flattened output size of ``module`` for one input of ``shape`` (no batch)."""
    with torch.no_grad():
        return int(module(torch.zeros(1, *shape)).flatten(1).shape[1])


def conv_problem(size: int, kernels, strides) -> str | None:
    """Why ``_conv_stack``'s layers of ``kernels`` / ``strides`` (padding (k - s + 1) // 2) cannot take an input
    ``size`` wide, or None."""
    for layer, (k, st) in enumerate(zip(kernels, strides), 1):
        if k < max(1, st - 1):
            return f"kernel {k} of conv layer {layer} must be >= {max(1, st - 1)} (its stride is {st})"
        size = _conv_out(size, k, st)
        if size < 1:
            return f"conv layer {layer} (kernel {k}, stride {st}) leaves nothing of the input"
    return None


def layers_problem(channels, kernels, strides) -> str | None:
    """Why ``channels`` and ``kernels`` do not give the layers of a ``_conv_stack`` with up to len(``strides``)
    layers (one entry each, a layer), or None."""
    if not 1 <= len(kernels) <= len(strides) or len(channels) != len(kernels):
        return (f"{len(channels)} channel counts and {len(kernels)} kernels: needs one of each a conv layer, 1 to "
                f"{len(strides)} layers")
    return None


def oversized_kernel(size: int, kernels, strides) -> str | None:
    """Why a kernel of ``_conv_stack`` is wider than its layer's input (padding keeps such a layer's output, but
    its weights and compute grow as k^d: a 100^3 kernel takes GBs), or None. Assumes ``conv_problem`` passed."""
    for layer, (k, st) in enumerate(zip(kernels, strides), 1):
        if k > size:
            return f"kernel {k} of conv layer {layer} is larger than its input ({size} wide)"
        size = _conv_out(size, k, st)
    return None


def _conv_out(size: int, k: int, stride: int) -> int:
    """The output width of a ``_conv_stack`` layer on an input ``size`` wide."""
    return (size + 2 * ((k - stride + 1) // 2) - k) // stride + 1


def _conv_stack(conv, in_channels: int, channels, kernels, strides, activation: str) -> nn.Sequential:
    """Two conv layers (``conv`` = nn.Conv2d / nn.Conv3d) with padding (k - s + 1) // 2, each followed by the
    activation, then Flatten. Kernel = stride makes a layer a patch embedding (a plain GEMM on the GPU)."""
    layers, c_in = [], in_channels
    for c_out, k, st in zip(channels, kernels, strides):
        layers += [conv(c_in, c_out, kernel_size=k, stride=st, padding=(k - st + 1) // 2),
                   resolve_nn_activation(activation)]
        c_in = c_out
    return nn.Sequential(*layers, nn.Flatten(1))


class _ConvEncoder(nn.Module):
    """Two conv layers -> Flatten -> Linear -> embed. ``channels_last``: the activations in the channels-last layout
    (cuDNN's native one for tensor cores: the same values without layout conversions of the activations)."""

    conv_class = nn.Conv2d
    strides = (4, 2)

    def __init__(self, shape: tuple[int, ...], channels, embed_dim: int, activation: str, kernels,
                 channels_last: bool = False):
        super().__init__()
        problem = layers_problem(channels, kernels, self.strides)
        if problem is not None:
            raise ValueError(f"{type(self).__name__}: {problem}")
        problem = conv_problem(min(shape[1:]), kernels, self.strides)
        if problem is not None:
            raise ValueError(f"{type(self).__name__}: an input of {list(shape)}: {problem}")
        self.conv = _conv_stack(self.conv_class, shape[0], channels, kernels, self.strides, activation)
        self.linear = nn.Sequential(nn.Linear(_out_dim(self.conv, shape), embed_dim), resolve_nn_activation(activation))
        self.channels_last = bool(channels_last)  # the input only: weights stay contiguous (collectives need it)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.float()
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last_3d if x.dim() == 5 else torch.channels_last)
        return self.linear(self.conv(x))


class GridEncoder(_ConvEncoder):
    """f^G: Conv3d(k, s2) x2 -> Flatten -> Linear -> embed. Input [B, C, R, R, R] (any float dtype). Three channel
    counts and kernels give a third stride-2 layer, so that a grid twice as fine (``sim.grid_res`` 40) reaches the
    Linear at the size of the default one."""

    conv_class = nn.Conv3d
    strides = (2, 2, 2)  # the first len(channels) of them

    def __init__(self, shape: tuple[int, ...], channels=(16, 32), embed_dim: int = 256, activation: str = "elu",
                 kernels=(3, 3), channels_last: bool = False):
        super().__init__(shape, channels, embed_dim, activation, kernels, channels_last)


class FrameEncoder(_ConvEncoder):
    """f^S: Conv2d(k, s4) -> Conv2d(k, s2) -> Flatten -> Linear -> embed. Input [B, C, H, W]: K grey frames
    (C = K) or K RGB frames (C = 3 K, frame k in channels 3 k .. 3 k + 2)."""

    def __init__(self, shape: tuple[int, ...], channels=(16, 32), embed_dim: int = 256, activation: str = "elu",
                 kernels=(8, 4), channels_last: bool = False):
        super().__init__(shape, channels, embed_dim, activation, kernels, channels_last)


class VectorEncoder(nn.Module):
    """s^A: MLP on the flattened pose history. Input [B, T, D] or [B, D]."""

    def __init__(self, shape: tuple[int, ...], hidden_dims=(256,), embed_dim: int = 256, activation: str = "elu"):
        super().__init__()
        numel = 1
        for s in shape:
            numel *= int(s)
        self.flatten = nn.Flatten(1)
        self.mlp = MLP(numel, embed_dim, list(hidden_dims), activation, last_activation=activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.flatten(x.float()))


def make_encoder(shape: tuple[int, ...], embed_dim: int, activation: str, grid_channels, frame_channels,
                 pose_hidden_dims, grid_kernels=(3, 3), frame_kernels=(8, 4), channels_last=False) -> nn.Module:
    """The encoder for an observation group of per-sample ``shape``: 4-D -> grid, 3-D image-like -> frames."""
    if len(shape) == 4:
        return GridEncoder(shape, grid_channels, embed_dim, activation, grid_kernels, channels_last)
    if len(shape) == 3 and shape[1] >= 8 and shape[2] >= 8:
        return FrameEncoder(shape, frame_channels, embed_dim, activation, frame_kernels, channels_last)
    if len(shape) in (1, 2, 3):
        return VectorEncoder(shape, pose_hidden_dims, embed_dim, activation)
    raise ValueError(f"No encoder for an observation of shape {list(shape)} (expected [C,R,R,R], [K,H,W] or [T,D]).")


class MultiSourceModel(MLPModel):
    """rsl-rl model: one encoder per observation group -> fused 256-d state embedding -> head MLP (-> distribution).

    Args (besides rsl-rl's ``obs, obs_groups, obs_set, output_dim, hidden_dims, activation, distribution_cfg``):
        embed_dim: size of each source embedding and of the fused state embedding (256, as in the paper).
        grid_channels / frame_channels: channels of the conv layers of f^G (two or three) / f^S (two).
        grid_kernels / frame_kernels: their kernel sizes (strides 2, 2, 2 / 4, 2); kernel = stride is a patch
            embedding.
        channels_last: run the convolutions in the channels-last layout (same results, faster with cuDNN).
        pose_hidden_dims: hidden layers of the pose-history MLP.
        cnns: encoders to share (rsl-rl's ``share_cnn_encoders`` passes the actor's ``cnns`` to the critic).
        obs_normalization: not supported (the grid and frames are already in [0, 1] / [-1, 1]).

    Shared encoders: the model that receives ``cnns`` (the critic) borrows them. Its ``parameters()`` leave them out,
    so PPO's optimizer, gradient-norm clipping and multi-GPU gradient all-reduce (which chain the actor's and the
    critic's parameters) see each shared weight once; its ``state_dict`` keeps them. The owner (the actor) hands its
    last source embeddings to the borrower: a critic call on the very same observation object, in the same grad
    mode, right after the actor's reuses them instead of encoding again (PPO's ``act`` and ``update`` call the actor
    and then the critic on one batch), so sharing also halves the encoder compute. The handoff is used once. A
    borrower's groups beyond the shared ones (a critic's privileged ground truth, ``observations.privileged_critic``)
    get encoders of its own, after the shared ones.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (256, 256),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        embed_dim: int = 256,
        grid_channels: tuple[int, int] | list[int] = (16, 32),
        frame_channels: tuple[int, int] | list[int] = (16, 32),
        pose_hidden_dims: tuple[int, ...] | list[int] = (256,),
        grid_kernels: tuple[int, int] | list[int] = (3, 3),
        frame_kernels: tuple[int, int] | list[int] = (8, 4),
        channels_last: bool = False,
        bounded_mean: bool = False,
        cnns: nn.ModuleDict | None = None,
    ) -> None:
        if obs_normalization:
            raise ValueError("MultiSourceModel does not normalize observations; set obs_normalization=False.")
        self.embed_dim = int(embed_dim)
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, False, distribution_cfg)
        self.borrows_encoders = cnns is not None
        self.shared_groups = list(cnns.keys()) if cnns is not None else []
        own = [g for g in self.obs_groups if g not in self.shared_groups]
        if cnns is not None:
            if self.obs_groups[:len(cnns)] != self.shared_groups:
                raise ValueError(f"Shared encoders {list(cnns.keys())} are not the first of groups {self.obs_groups}.")
            cnns.handoff = EmbeddingHandoff()  # the owner's embeddings of the shared groups can be reused
        encoders = {g: make_encoder(self.obs_shapes[g], self.embed_dim, activation, tuple(grid_channels),
                                    tuple(frame_channels), tuple(pose_hidden_dims), tuple(grid_kernels),
                                    tuple(frame_kernels), channels_last) for g in own}
        # a borrower's own groups (a critic's privileged ones) get their own encoders after the shared ones
        self.cnns = cnns if not own else nn.ModuleDict({**(cnns or {}), **encoders})
        self._handoff = cnns.handoff if cnns is not None else None
        self.fuse = nn.Sequential(
            nn.Linear(len(self.obs_groups) * self.embed_dim, self.embed_dim), resolve_nn_activation(activation)
        )
        if bounded_mean:  # a Gaussian mean squashed into the action box [-1, 1]
            if not isinstance(self.distribution, GaussianDistribution):
                raise ValueError("bounded_mean needs the GaussianDistribution (its mean is the head's output).")
            self.mlp.append(nn.Tanh())
        self.mlp.append(Float32())  # parameterless, as the Tanh: the state dict keeps rsl-rl's keys

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = list(obs_groups[obs_set])
        if not groups:
            raise ValueError(f"Observation set '{obs_set}' has no groups.")
        self.obs_shapes = {g: tuple(int(s) for s in obs[g].shape[1:]) for g in groups}
        return groups, sum(int(torch.Size(s).numel()) for s in self.obs_shapes.values())

    def _get_latent_dim(self) -> int:
        return self.embed_dim

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        """The fused state embedding s_t [B, embed_dim]."""
        if self.borrows_encoders:
            shared = self._handoff.take(obs)
            if shared is None:
                shared = torch.cat([self.cnns[g](obs[g]) for g in self.shared_groups], dim=-1)
            own = [self.cnns[g](obs[g]) for g in self.obs_groups[len(self.shared_groups):]]
            return self.fuse(torch.cat([shared, *own], dim=-1) if own else shared)
        embeddings = torch.cat([self.cnns[g](obs[g]) for g in self.obs_groups], dim=-1)
        handoff = getattr(self.cnns, "handoff", None)
        if handoff is not None:
            handoff.put(obs, embeddings)
        return self.fuse(embeddings)

    def parameters(self, recurse: bool = True):
        """The model's parameters; a borrower's leave out the shared encoders (their owner yields them)."""
        if not self.borrows_encoders:
            yield from super().parameters(recurse)
            return
        shared = {id(p) for g in self.shared_groups for p in self.cnns[g].parameters()}
        for p in super().parameters(recurse):
            if id(p) not in shared:
                yield p

    def as_jit(self) -> nn.Module:
        return ExportablePolicy(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return OnnxPolicy(self)


class Float32(nn.Module):
    """Casts its input to float32 (the head's last module)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.float()


class EmbeddingHandoff:
    """The owner's last source embeddings [B, groups x embed_dim], for one borrower call on the same observations."""

    def __init__(self) -> None:
        self._obs = None
        self._grad = False
        self._embeddings = None

    def put(self, obs: TensorDict, embeddings: torch.Tensor) -> None:
        self._obs, self._grad, self._embeddings = obs, torch.is_grad_enabled(), embeddings

    def take(self, obs: TensorDict) -> torch.Tensor | None:
        """The embeddings if ``obs`` is the object they were computed from (and grad mode matches), else None."""
        embeddings = self._embeddings if obs is self._obs and self._grad == torch.is_grad_enabled() else None
        self._obs = self._embeddings = None
        return embeddings


class ExportablePolicy(nn.Module):
    """The deterministic policy with its encoders: ``forward([obs[g] for g in input_names]) -> actions [B, A]``.

    TorchScript-able (``torch.jit.script``); the inputs are a list ordered as ``input_names``.
    """

    input_names: List[str]
    input_shapes: List[List[int]]

    def __init__(self, model: MultiSourceModel) -> None:
        super().__init__()
        self.input_names = list(model.obs_groups)
        self.input_shapes = [list(model.obs_shapes[g]) for g in model.obs_groups]
        self.encoders = nn.ModuleList([copy.deepcopy(model.cnns[g]) for g in model.obs_groups])
        self.fuse = copy.deepcopy(model.fuse)
        self.mlp = copy.deepcopy(model.mlp)
        if model.distribution is not None:
            self.deterministic_output = model.distribution.as_deterministic_output_module()
        else:
            self.deterministic_output = nn.Identity()

    def forward(self, obs: list[torch.Tensor]) -> torch.Tensor:
        latents: list[torch.Tensor] = []
        i = 0
        for encoder in self.encoders:
            latents.append(encoder(obs[i]))
            i += 1
        return self.deterministic_output(self.mlp(self.fuse(torch.cat(latents, dim=-1))))

    @torch.jit.export
    def reset(self) -> None:
        """No recurrent state (kept for rsl-rl's export interface)."""


class OnnxPolicy(nn.Module):
    """``ExportablePolicy`` with one positional input per observation group, for ``torch.onnx.export``."""

    def __init__(self, model: MultiSourceModel) -> None:
        super().__init__()
        self.policy = ExportablePolicy(model)
        self.input_names = list(self.policy.input_names)
        self.output_names = ["actions"]

    def forward(self, *obs: torch.Tensor) -> torch.Tensor:
        return self.policy(list(obs))

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return tuple(torch.zeros(2, *s) for s in self.policy.input_shapes)


# What torch.onnx.export (dynamo) says on every export that is harmless here: its op registry's note that torchvision
# (whose detection ops this network does not use) is absent, torch.export's own use of the deprecated ``LeafSpec``,
# and that the inputs' shared batch axis keeps one name. ``_quiet_onnx_export`` drops only these, only meanwhile.
_ONNX_REGISTRY_LOGGER = "torch.onnx._internal.exporter._registration"
_HARMLESS_ONNX_WARNINGS = (
    (FutureWarning, r"`isinstance\(treespec, LeafSpec\)` is deprecated"),
    (UserWarning, r"# The axis name: .* will not be used, since it shares the same shape constraints"),
)


class _DropTorchvisionNotice(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("torchvision is not installed")


@contextlib.contextmanager
def _quiet_onnx_export():
    """Within: ``torch.onnx.export``'s known-harmless warnings and torchvision notices are dropped (nothing else)."""
    log, notice = logging.getLogger(_ONNX_REGISTRY_LOGGER), _DropTorchvisionNotice()
    log.addFilter(notice)
    try:
        with warnings.catch_warnings():
            for category, message in _HARMLESS_ONNX_WARNINGS:
                warnings.filterwarnings("ignore", message=message, category=category)
            yield
    finally:
        log.removeFilter(notice)


def export_policy(model: MultiSourceModel, directory: str, jit_name: str = "policy.pt",
                  onnx_name: str | None = "policy.onnx") -> dict[str, str]:
    """Write the deterministic policy with its encoders as TorchScript (and ONNX, opset 18, dynamic batch).

    Returns {"jit": path, "onnx": path}. The TorchScript module takes a list of tensors in ``input_names`` order;
    the ONNX graph has one input per observation group, named after it, and the output ``actions``. The ONNX
    exporter's known-harmless notices (``_quiet_onnx_export``) are kept out of the console.
    """
    os.makedirs(directory, exist_ok=True)
    paths = {}
    policy = ExportablePolicy(model).to("cpu").eval()
    paths["jit"] = os.path.join(directory, jit_name)
    torch.jit.script(policy).save(paths["jit"])
    if onnx_name is not None:
        onnx_model = OnnxPolicy(model).to("cpu").eval()
        paths["onnx"] = os.path.join(directory, onnx_name)
        batch = torch.export.Dim("batch", min=1)
        with _quiet_onnx_export():
            torch.onnx.export(
                onnx_model,
                onnx_model.get_dummy_inputs(),
                paths["onnx"],
                input_names=onnx_model.input_names,
                output_names=onnx_model.output_names,
                opset_version=18,
                dynamo=True,
                verbose=False,
                external_data=False,
                dynamic_shapes=(tuple({0: batch} for _ in onnx_model.input_names),),
            )
    return paths
