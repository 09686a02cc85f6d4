"""Teacher and student networks of the 5D locomotion policy (paper §III-A) as rsl-rl models.

Teacher (PPO actor, :class:`PrivilegedEncoderModel`): a privileged-information encoder gives the latent
``l_bar = E(o_priv)``; an MLP gives the action ``a_bar = pi([o_prop, l_bar])``.

Student (:class:`GRUStudentModel`): the encoder is replaced by a GRU over the proprioceptive history,
``l = head(GRU(o_prop_{<=t}))``, and an MLP gives ``a = pi_s([o_prop, l])``.

DAgger (:class:`LatentDistillation`, rsl-rl's ``Distillation``: the student acts, the teacher labels) with the
paper's loss ``L = |l_bar - l|^2 + |a_bar - a|^2`` (the latent term weighted by ``latent_loss_coef``).

rsl-rl resolves these classes from their ``class_name``, e.g.
``"quadwbg_ms.rl.loco_models:PrivilegedEncoderModel"``. Observations are normalised by the models' empirical
normalisers (``obs_normalization=True``) before the encoder / GRU.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
from rsl_rl.algorithms import Distillation
from rsl_rl.models import MLPModel, RNNModel
from rsl_rl.modules import MLP
from rsl_rl.utils import unpad_trajectories
from tensordict import TensorDict


class PrivilegedEncoderModel(MLPModel):
    """MLP policy whose last observation group (``privileged_group``) goes through an encoder first.

    Args (beyond :class:`rsl_rl.models.MLPModel`'s):
        encoder_hidden_dims: hidden layers of the privileged encoder.
        latent_dim: size of the privileged latent ``l_bar``.
        privileged_group: the observation group the encoder reads; must be the last of the model's groups.
    """

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 hidden_dims=(512, 256, 128), activation: str = "elu", obs_normalization: bool = False,
                 distribution_cfg: dict | None = None, encoder_hidden_dims=(64,), latent_dim: int = 16,
                 privileged_group: str = "privileged"):
        if obs_groups[obs_set][-1] != privileged_group:
            raise ValueError(f"obs_groups[{obs_set!r}] must end with {privileged_group!r}: {obs_groups[obs_set]}")
        self.privileged_dim = obs[privileged_group].shape[-1]
        self.privileged_latent_dim = latent_dim
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg)
        self.encoder = MLP(self.privileged_dim, latent_dim, list(encoder_hidden_dims), activation)

    @property
    def direct_dim(self) -> int:
        """Size of the observations that bypass the encoder (the proprioception)."""
        return self.obs_dim - self.privileged_dim

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        x = super().get_latent(obs)
        return torch.cat([x[..., :self.direct_dim], self.encoder(x[..., self.direct_dim:])], dim=-1)

    def privileged_latent(self, obs: TensorDict) -> torch.Tensor:
        """The latent ``l_bar`` of the privileged observations. Shape: (N, latent_dim)"""
        x = super().get_latent(obs)
        return self.encoder(x[..., self.direct_dim:])

    def _get_latent_dim(self) -> int:
        return self.obs_dim - self.privileged_dim + self.privileged_latent_dim

    def as_jit(self) -> nn.Module:
        return _TorchEncoderPolicy(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        raise NotImplementedError("ONNX export of the encoder policy is not implemented; use as_jit")


class GRUStudentModel(RNNModel):
    """GRU student: ``l = head(GRU(o))``, ``a = MLP([o, l])``, with ``o`` the normalised student observations.

    The last forward pass leaves its latent estimate in :attr:`latent_estimate` and its observations in
    :attr:`last_observations` (as rsl-rl's distribution modules keep the parameters of their last update), which
    :class:`LatentDistillation` uses for the latent loss.

    Args (beyond :class:`rsl_rl.models.RNNModel`'s):
        latent_dim: size of the estimated latent ``l`` (the teacher's ``latent_dim``).
    """

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 hidden_dims=(512, 256, 128), activation: str = "elu", obs_normalization: bool = False,
                 distribution_cfg: dict | None = None, rnn_type: str = "gru", rnn_hidden_dim: int = 256,
                 rnn_num_layers: int = 1, latent_dim: int = 16):
        self.privileged_latent_dim = latent_dim
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization,
                         distribution_cfg, rnn_type, rnn_hidden_dim, rnn_num_layers)
        self.latent_head = nn.Linear(rnn_hidden_dim, latent_dim)
        self.latent_estimate: torch.Tensor | None = None
        self.last_observations: TensorDict | None = None

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        x = MLPModel.get_latent(self, obs)
        h = self.rnn(x, masks, hidden_state).squeeze(0)
        if masks is not None:  # batch mode: the RNN output is unpadded, so is the direct path
            x = unpad_trajectories(x, masks)
        self.latent_estimate = self.latent_head(h)
        self.last_observations = obs
        return torch.cat([x, self.latent_estimate], dim=-1)

    def _get_latent_dim(self) -> int:
        return self.obs_dim + self.privileged_latent_dim

    def as_jit(self) -> nn.Module:
        return _TorchGRUStudentPolicy(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        raise NotImplementedError("ONNX export of the GRU student is not implemented; use as_jit")


class LatentDistillation(Distillation):
    """rsl-rl ``Distillation`` with the latent term: ``L = |a_bar - a|^2 + latent_loss_coef * |l_bar - l|^2``.

    The student must be a :class:`GRUStudentModel` and the teacher a :class:`PrivilegedEncoderModel`. The latent
    term is added inside the loss function that rsl-rl calls right after the student's forward pass on each batch,
    so rsl-rl's update loop (truncated BPTT, hidden-state handling) is used as is. ``update`` reports ``action``
    and ``latent`` (mean per batch) beside rsl-rl's ``behavior`` (their weighted sum).

    Args (beyond rsl-rl's ``Distillation``):
        latent_loss_coef: weight of the latent term (0: the action term alone, as rsl-rl).
    """

    def __init__(self, student: GRUStudentModel, teacher: PrivilegedEncoderModel, storage,
                 latent_loss_coef: float = 1.0, **kwargs):
        super().__init__(student, teacher, storage, **kwargs)
        self.latent_loss_coef = latent_loss_coef
        self._action_loss_fn = self.loss_fn
        self.loss_fn = self._student_loss
        self._loss_sums = [0.0, 0.0, 0]

    def _student_loss(self, actions: torch.Tensor, teacher_actions: torch.Tensor) -> torch.Tensor:
        action_loss = self._action_loss_fn(actions, teacher_actions)
        with torch.no_grad():
            target = self._raw_teacher.privileged_latent(self._raw_student.last_observations)
        latent_loss = self._action_loss_fn(self._raw_student.latent_estimate, target)
        self._loss_sums[0] += action_loss.item()
        self._loss_sums[1] += latent_loss.item()
        self._loss_sums[2] += 1
        return action_loss + self.latent_loss_coef * latent_loss

    def update(self) -> dict[str, float]:
        self._loss_sums = [0.0, 0.0, 0]
        losses = super().update()
        n = max(self._loss_sums[2], 1)
        losses.update(action=self._loss_sums[0] / n, latent=self._loss_sums[1] / n)
        return losses


class _TorchEncoderPolicy(nn.Module):
    """TorchScript teacher: normalised ``[o_prop, o_priv]`` (N, 85) -> deterministic action (N, 12)."""

    def __init__(self, model: PrivilegedEncoderModel):
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.encoder = copy.deepcopy(model.encoder)
        self.mlp = copy.deepcopy(model.mlp)
        self.deterministic_output = (model.distribution.as_deterministic_output_module()
                                     if model.distribution is not None else nn.Identity())
        self.direct_dim = model.direct_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.obs_normalizer(x)
        z = self.encoder(x[:, self.direct_dim:])
        return self.deterministic_output(self.mlp(torch.cat([x[:, :self.direct_dim], z], dim=-1)))

    @torch.jit.export
    def reset(self) -> None:
        pass


class _TorchGRUStudentPolicy(nn.Module):
    """TorchScript student: ``o_prop`` (N, 64) -> deterministic action (N, 12), keeping the GRU state.

    The hidden state restarts from zeros on :meth:`reset` and whenever the batch size changes.
    """

    def __init__(self, model: GRUStudentModel):
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.rnn = copy.deepcopy(model.rnn.rnn).cpu()
        self.latent_head = copy.deepcopy(model.latent_head)
        self.mlp = copy.deepcopy(model.mlp)
        self.deterministic_output = (model.distribution.as_deterministic_output_module()
                                     if model.distribution is not None else nn.Identity())
        self.register_buffer("hidden_state", torch.zeros(self.rnn.num_layers, 1, self.rnn.hidden_size))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.obs_normalizer(x)
        if self.hidden_state.shape[1] != x.shape[0]:
            self.hidden_state = torch.zeros(self.rnn.num_layers, x.shape[0], self.rnn.hidden_size, device=x.device)
        y, h = self.rnn(x.unsqueeze(0), self.hidden_state)
        self.hidden_state = h
        latent = self.latent_head(y.squeeze(0))
        return self.deterministic_output(self.mlp(torch.cat([x, latent], dim=-1)))

    @torch.jit.export
    def reset(self) -> None:
        self.hidden_state = torch.zeros_like(self.hidden_state)


__all__ = ["GRUStudentModel", "LatentDistillation", "PrivilegedEncoderModel"]
