"""Value Disagreement Sampling (Zhang et al., 2020).

An ensemble of Q-networks Q_e(s, a) is trained by TD(0) on the agent's transitions
(target r + gamma Q_e(s', pi(s')) with the agent's deterministic policy pi). After each
update, 1000 candidate contexts c are drawn uniformly and scored by the ensemble's
disagreement, the standard deviation over e of Q_e(s0(c), pi(s0(c))); contexts are then
sampled from the candidates in proportion to it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from pydantic import Field, PositiveInt
from torch import nn

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.threads import single_threaded

from ._baselines import seeded_torch


class QEnsemble(nn.Module):
    """E independent MLPs Q_e(x), evaluated together with batched matrix products."""

    def __init__(self, n_members: int, in_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.n_members = n_members
        sizes = [in_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / np.sqrt(fan_in)  # nn.Linear's default init, per member
            self.weights.append(
                nn.Parameter(torch.empty(n_members, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.biases.append(
                nn.Parameter(torch.empty(n_members, 1, fan_out).uniform_(-bound, bound))
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, in) shared by all members, or (E, B, in); returns Q of shape (E, B)."""
        h = x.expand(self.n_members, *x.shape) if x.dim() == 2 else x
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.tanh(h)
        return h.squeeze(-1)


@single_threaded(blas=False)
def train_q_ensemble(
    model: QEnsemble,
    optimizer: torch.optim.Optimizer,
    x: np.ndarray,
    rewards: np.ndarray,
    x_next: np.ndarray,
    terminal: np.ndarray,
    gamma: float,
    n_ep: int,
    n_batch: int,
    rng: np.random.Generator,
) -> list[float]:
    """TD(0) regression of every member: n_ep epochs of n_batch minibatches, each member
    with its own shuffling; x = [s, a], x_next = [s', pi(s')]. Returns the epochs' mean loss."""
    xt = torch.as_tensor(x, dtype=torch.float32)
    xn = torch.as_tensor(x_next, dtype=torch.float32)
    r = torch.as_tensor(rewards, dtype=torch.float32)
    notdone = 1.0 - torch.as_tensor(terminal, dtype=torch.float32)
    n, e = len(xt), model.n_members
    losses = []
    for _ in range(n_ep):
        perm = torch.as_tensor(np.stack([rng.permutation(n) for _ in range(e)]))
        total = 0.0
        for mb in torch.tensor_split(perm, min(n_batch, n), dim=1):
            with torch.no_grad():
                target = r[mb] + gamma * notdone[mb] * model(xn[mb])
            loss = ((model(xt[mb]) - target) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach())
        losses.append(total / max(1, min(n_batch, n)))
    return losses


def disagreement_probabilities(d: np.ndarray) -> np.ndarray:
    """P(c_j) ∝ d(c_j) (uniform if the ensemble agrees everywhere)."""
    d = np.clip(np.nan_to_num(np.asarray(d, dtype=float)), 0.0, None)
    if d.sum() <= 0:
        return np.full(len(d), 1.0 / len(d))
    return d / d.sum()


class VDSParams(PluginParams):
    """VDS's parameters (defaults: Zhang et al.'s, as the paper uses them)."""

    lr: float = Field(5e-4, gt=0.0, description="lr: Adam learning rate of the Q ensemble")
    n_ep: int = Field(3, ge=1, description="n_ep: epochs over the transitions per update")
    n_batch: int = Field(40, ge=1, description="n_batch: minibatches per epoch")
    n_members: int = Field(5, ge=2, description="Q-networks in the ensemble")
    hidden: list[PositiveInt] = Field([128, 128, 128], description="hidden layer sizes (tanh)")
    n_candidates: int = Field(1000, ge=1, description="uniform candidate contexts per update")
    buffer_size: int | None = Field(
        None, ge=1, description="transitions kept for training (default: one iteration's)"
    )


class VDS(Curriculum[VDSParams]):
    """Value disagreement sampling with a TD(0)-trained Q ensemble."""

    display_name = "VDS"
    uses_target = False  # never reads ctx.target
    needs_transitions = True
    requires = ("policy_fn", "initial_obs_fn")  # Q(s0, pi(s0), c) of candidate contexts
    # The ensemble and its optimiser exist once the first transitions fixed their input size;
    # load_state_dict builds them before the base class loads into them.
    state_fields = (
        *("model", "optimizer", "buffer", "_pending", "_steps", "n_updates"),
        *("candidates", "probs"),  # the distribution sampled since the last update
    )

    def __init__(self, params: VDSParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        # Set it to score candidates by another function of the contexts, (m, d) -> (m,),
        # instead of the ensemble's disagreement (a test's known score, an ablation).
        self.disagreement_fn: Callable[[np.ndarray], np.ndarray] | None = None
        self.model: QEnsemble | None = None
        self.optimizer: torch.optim.Optimizer | None = None
        self._pending: list[tuple[np.ndarray, ...]] = []
        self.buffer: dict[str, np.ndarray] | None = None
        self._steps: np.ndarray | None = None  # per env slot, steps into the running episode
        self.candidates: np.ndarray | None = None
        self.probs: np.ndarray | None = None
        self.n_updates = 0

    # ------------------------------------------------------------------ networks
    def _build(self, in_dim: int) -> None:
        with seeded_torch(self.rng):
            self.model = QEnsemble(self.params.n_members, in_dim, self.params.hidden)
        # Fused: one kernel per step for all parameters, ~11 % of the update (benchmarks/
        # results/run_cost.md); the same Adam update up to float round-off.
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.params.lr, fused=True)

    def ensemble_disagreement(self, contexts: np.ndarray) -> np.ndarray:
        """std_e Q_e(s0(c), pi(s0(c))) for each context (the ensemble must exist)."""
        if self.ctx.initial_obs_fn is None or self.ctx.policy_fn is None:
            raise RuntimeError("VDS needs CurriculumContext.initial_obs_fn and policy_fn")
        assert self.model is not None, "the ensemble is built by the first update that trains it"
        s0 = np.asarray(self.ctx.initial_obs_fn(contexts, self.rng), dtype=np.float32)
        a0 = np.asarray(self.ctx.policy_fn(s0), dtype=np.float32).reshape(len(s0), -1)
        with torch.no_grad(), single_threaded(blas=False):
            q = self.model(torch.as_tensor(np.concatenate([s0, a0], axis=1)))
        return q.std(dim=0, unbiased=False).numpy().astype(float)

    # ------------------------------------------------------------------ data
    def observe_transitions(self, obs, actions, rewards, next_obs, dones, contexts) -> None:
        n = len(dones)
        if self._steps is None or len(self._steps) != n:
            self._steps = np.zeros(n, dtype=np.int64)
        self._steps += 1
        dones = np.asarray(dones, dtype=bool)
        horizon = self.ctx.horizon
        # A time-limit end bootstraps; a termination does not (all ends count as terminations
        # when the loop does not tell the horizon).
        truncated = (self._steps >= horizon) if horizon is not None else np.zeros(n, bool)
        terminal = dones & ~truncated
        self._steps[dones] = 0
        self._pending.append(
            (
                np.asarray(obs, dtype=np.float32).reshape(n, -1),
                np.asarray(actions, dtype=np.float32).reshape(n, -1),
                np.asarray(rewards, dtype=np.float32).reshape(n),
                np.asarray(next_obs, dtype=np.float32).reshape(n, -1),
                terminal.astype(np.float32),
            )
        )

    def observe(self, batch: EpisodeBatch) -> None:
        # Called every iteration (also during n_offset): keeps the transition buffer bounded.
        self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        cols = [np.concatenate(c) for c in zip(*self._pending, strict=True)]
        self._pending = []
        keys = ("obs", "actions", "rewards", "next_obs", "terminal")
        if self.buffer is not None:
            cols = [np.concatenate([self.buffer[k], c]) for k, c in zip(keys, cols, strict=True)]
        size = self.params.buffer_size or self.ctx.steps_per_iteration or len(cols[0])
        self.buffer = {k: c[-size:] for k, c in zip(keys, cols, strict=True)}

    # ------------------------------------------------------------------ curriculum
    def sample(self, n: int) -> np.ndarray:
        if self.candidates is None:
            return self.ctx.space.uniform(n, self.rng)
        return self.candidates[self.rng.choice(len(self.candidates), size=n, p=self.probs)].copy()

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        self._flush()
        info: dict[str, Any] = {
            "transitions": 0 if self.buffer is None else len(self.buffer["rewards"])
        }
        score: Callable[[np.ndarray], np.ndarray]
        if self.disagreement_fn is None:
            if self.buffer is None or len(self.buffer["rewards"]) == 0:
                return {**info, "trained": False}
            if self.ctx.policy_fn is None:
                raise RuntimeError(
                    "VDS needs the agent's policy: CurriculumContext.policy_fn is None"
                )
            b = self.buffer
            x = np.concatenate([b["obs"], b["actions"]], axis=1)
            next_a = np.asarray(self.ctx.policy_fn(b["next_obs"]), dtype=np.float32)
            x_next = np.concatenate([b["next_obs"], next_a.reshape(len(x), -1)], axis=1)
            if self.model is None:
                self._build(x.shape[1])
            assert self.model is not None and self.optimizer is not None  # _build sets both
            p = self.params
            losses = train_q_ensemble(
                self.model,
                self.optimizer,
                x,
                b["rewards"],
                x_next,
                b["terminal"],
                self.ctx.gamma,
                p.n_ep,
                p.n_batch,
                self.rng,
            )
            info.update(trained=True, td_loss_first_epoch=losses[0], td_loss_last_epoch=losses[-1])
            score = self.ensemble_disagreement
        else:
            score = self.disagreement_fn
        candidates = self.ctx.space.uniform(self.params.n_candidates, self.rng)
        d = np.asarray(score(candidates), dtype=float).reshape(-1)
        self.candidates, self.probs = candidates, disagreement_probabilities(d)
        self.n_updates += 1
        info.update(
            disagreement_mean=float(d.mean()),
            disagreement_max=float(d.max()),
            sampling_entropy=float(-(self.probs * np.log(self.probs + 1e-300)).sum()),
        )
        return info

    # ------------------------------------------------------------------ io
    def snapshot(self) -> Snapshot:
        if self.candidates is None:  # uniform samples until the first update
            return super().snapshot()
        assert self.probs is not None  # update sets candidates and probs together
        return Snapshot(particles=self.candidates.copy(), weights=self.probs.copy())

    def state_dict(self) -> dict[str, Any]:
        in_dim = None if self.model is None else int(self.model.weights[0].shape[1])
        return {**super().state_dict(), "in_dim": in_dim}

    def episodes_abandoned(self) -> None:
        """The loop reset every slot: restart the per-slot step counters."""
        self._steps = None

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("model") is not None and self.model is None:
            self._build(int(state["in_dim"]))  # its init draw from self.rng is overwritten next
        super().load_state_dict(state)
