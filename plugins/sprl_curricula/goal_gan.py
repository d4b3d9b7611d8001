"""GoalGAN (Florensa et al., 2018): a GAN that generates goals of intermediate difficulty.

Each generated goal (context) is played ``rollouts_per_goal`` times; it is labelled "good"
(a goal of intermediate difficulty, GOID) when its success rate lies in [R_min, R_max] =
[0.25, 0.75]. After n_rollout labelled goals a least-squares GAN is trained: the
discriminator D regresses good goals to b = 1 and bad and generated goals to a = -1, the
generator G pushes D(G(z)) to c = 1 (Florensa et al. use c = 0; docs/baselines.md says why).
Goals are G(z) + N(0, (delta_noise * range)^2); with probability p_success a goal is instead
replayed (with the same noise) from the buffer of goals already mastered (success rate above
R_max). Before any data the GAN is pretrained to
generate the initial context distribution.

Two details follow the paper's reference code by default (docs/baselines.md says how they
differ from Florensa et al.'s text): a replayed goal is played once and not labelled
(``replay: once``), and the GAN is the reference code's port of Florensa et al.'s
(``gan: reference``: Xavier initialisation, a LeakyReLU discriminator on goals normalised by
the box, one discriminator step on the labelled goals in order together with generated ones,
the generator stepped on the same noise). ``replay: labelled`` and ``gan: plain`` are sprl
0.1's GoalGAN.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, PositiveInt
from scipy.spatial import cKDTree
from torch import nn

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.errors import ConfigError
from sprlcli.threads import single_threaded

from ._baselines import LeanRMSprop, seeded_torch

# LSGAN targets of Florensa et al. (eq. 5): bad / generated -> a, good -> b, generator -> c.
LSGAN_A, LSGAN_B, LSGAN_C = -1.0, 1.0, 1.0


def mlp(sizes: Sequence[int], activation: type[nn.Module] | None = None) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation()`` (default ReLU) between them."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(activation() if activation is not None else nn.ReLU())
    return nn.Sequential(*layers)


class LeakyReLU01(nn.LeakyReLU):
    """The reference discriminator's activation, LeakyReLU with slope 0.1."""

    def __init__(self) -> None:
        super().__init__(negative_slope=0.1)


def xavier_init(module: nn.Module) -> None:
    """The reference code's initialisation: Xavier-uniform weights, zero biases."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)


class GoalGenerator(nn.Module):
    """G(z) = center + scale * tanh(MLP(z)).

    ``scale`` = half the box's range (default) keeps every goal inside the box; the reference
    code's generator uses the whole range (its GAN works on goals normalised to [-1/2, 1/2]
    per side, so a trained G mostly stays inside the box; goals are clipped to it)."""

    # Registered buffers: declared so the checker sees Tensors, not Module.__getattr__'s union.
    center: torch.Tensor
    half_range: torch.Tensor

    def __init__(
        self,
        noise_dim: int,
        layers: Sequence[int],
        low: np.ndarray,
        high: np.ndarray,
        scale: np.ndarray | None = None,
    ):
        super().__init__()
        self.net = mlp([noise_dim, *layers, len(low)])
        self.register_buffer("center", torch.as_tensor((low + high) / 2.0, dtype=torch.float32))
        # the name of the buffer stays 'half_range' so that checkpoints keep their keys
        scale = (high - low) / 2.0 if scale is None else scale
        self.register_buffer("half_range", torch.as_tensor(scale, dtype=torch.float32))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.center + self.half_range * torch.tanh(self.net(z))


class NormalisedInput(nn.Module):
    """D((x - center) / range): the reference discriminator sees goals normalised by the box."""

    center: torch.Tensor
    range: torch.Tensor

    def __init__(self, net: nn.Module, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("center", torch.as_tensor((low + high) / 2.0, dtype=torch.float32))
        self.register_buffer("range", torch.as_tensor(high - low, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.center) / self.range)


def goid_labels(success_rates: np.ndarray, r_min: float, r_max: float) -> np.ndarray:
    """y = 1 for goals of intermediate difficulty, R_min <= success rate <= R_max."""
    return ((success_rates >= r_min) & (success_rates <= r_max)).astype(float)


def lsgan_discriminator_loss(
    d_real: torch.Tensor, labels: torch.Tensor, d_fake: torch.Tensor
) -> torch.Tensor:
    """E[y (D(x) - b)^2 + (1 - y)(D(x) - a)^2] + E_z[(D(G(z)) - a)^2]."""
    real = labels * (d_real - LSGAN_B) ** 2 + (1.0 - labels) * (d_real - LSGAN_A) ** 2
    return real.mean() + ((d_fake - LSGAN_A) ** 2).mean()


def lsgan_joint_discriminator_loss(d: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """E[(D(x) - t)^2] over one batch of labelled and generated goals together, t = b for
    good goals and a for bad and generated ones (the reference code's form of eq. 5)."""
    return ((d - targets) ** 2).mean()


def reference_batch(n: int, batch_size: int, step: int) -> np.ndarray:
    """Rows of the reference code's ``step``-th minibatch of n labelled goals: batch_size
    consecutive ones from where the last ended, wrapping around; all n when n <= batch_size."""
    if n <= batch_size:
        return np.arange(n)
    return (step * batch_size + np.arange(batch_size)) % n


def lsgan_generator_loss(d_fake: torch.Tensor) -> torch.Tensor:
    """E_z[(D(G(z)) - c)^2]."""
    return ((d_fake - LSGAN_C) ** 2).mean()


def _requires_grad(params: Sequence[nn.Parameter], flag: bool) -> None:
    for p in params:
        p.requires_grad_(flag)


def _generator_step(
    discriminator: nn.Module,
    g_opt: torch.optim.Optimizer,
    d_params: Sequence[nn.Parameter],
    fake: torch.Tensor,
) -> torch.Tensor:
    """One generator step on ``fake`` = G(z) (with its graph), pushing D(G(z)) to c; returns
    its loss."""
    # D's weight gradients of the generator step would be discarded by the next
    # d_opt.zero_grad(): not computing them leaves every result bit for bit the same.
    _requires_grad(d_params, False)
    try:
        g_loss = lsgan_generator_loss(discriminator(fake).squeeze(-1))
        g_opt.zero_grad()
        g_loss.backward()
        g_opt.step()
    finally:
        _requires_grad(d_params, True)
    return g_loss


@single_threaded(blas=False)
def train_lsgan(
    generator: nn.Module,
    discriminator: nn.Module,
    g_opt: torch.optim.Optimizer,
    d_opt: torch.optim.Optimizer,
    goals: np.ndarray,
    labels: np.ndarray,
    steps: int,
    batch_size: int,
    noise_dim: int,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """``steps`` alternating discriminator / generator steps on minibatches drawn (with
    numpy randomness, so torch's global RNG is never used) from the labelled goals."""
    x_all = torch.as_tensor(goals, dtype=torch.float32)
    y_all = torch.as_tensor(labels, dtype=torch.float32)
    d_loss = g_loss = torch.tensor(0.0)
    d_params = list(discriminator.parameters())
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(len(x_all), size=batch_size))
        z = torch.as_tensor(rng.standard_normal((batch_size, noise_dim)), dtype=torch.float32)
        with torch.no_grad():
            fake = generator(z)
        d_loss = lsgan_discriminator_loss(
            discriminator(x_all[idx]).squeeze(-1), y_all[idx], discriminator(fake).squeeze(-1)
        )
        d_opt.zero_grad()
        d_loss.backward()
        d_opt.step()
        z = torch.as_tensor(rng.standard_normal((batch_size, noise_dim)), dtype=torch.float32)
        g_loss = _generator_step(discriminator, g_opt, d_params, generator(z))
    return float(d_loss.detach()), float(g_loss.detach())


@single_threaded(blas=False)
def train_lsgan_reference(
    generator: nn.Module,
    discriminator: nn.Module,
    g_opt: torch.optim.Optimizer,
    d_opt: torch.optim.Optimizer,
    goals: np.ndarray,
    labels: np.ndarray,
    steps: int,
    batch_size: int,
    noise_dim: int,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """``steps`` LSGAN steps as the reference code takes them: one discriminator step on the
    next minibatch of labelled goals (:func:`reference_batch`) together with batch_size goals
    G(z), then one generator step on the same z."""
    x_all = torch.as_tensor(goals, dtype=torch.float32)
    t_all = LSGAN_A + (LSGAN_B - LSGAN_A) * torch.as_tensor(labels, dtype=torch.float32)
    t_fake = torch.full((batch_size,), LSGAN_A)
    d_loss = g_loss = torch.tensor(0.0)
    d_params = list(discriminator.parameters())
    for step in range(steps):
        idx = torch.as_tensor(reference_batch(len(x_all), batch_size, step))
        z = torch.as_tensor(rng.standard_normal((batch_size, noise_dim)), dtype=torch.float32)
        # The D step leaves G as it is, so the G(z) it sees, kept with its graph, is also the
        # G(z) of the G step: one generator forward a step instead of two, the same bits.
        fake = generator(z)
        d = discriminator(torch.cat([x_all[idx], fake.detach()])).squeeze(-1)
        d_loss = lsgan_joint_discriminator_loss(d, torch.cat([t_all[idx], t_fake]))
        d_opt.zero_grad()
        d_loss.backward()
        d_opt.step()
        g_loss = _generator_step(discriminator, g_opt, d_params, fake)
    return float(d_loss.detach()), float(g_loss.detach())


class GoalGANParams(PluginParams):
    """GoalGAN's parameters (defaults: Florensa et al.'s, as the paper uses them)."""

    delta_noise: float = Field(
        0.1, ge=0.0, description="delta_noise: goal noise std as a share of the box range"
    )
    n_rollout: int = Field(200, ge=1, description="n_rollout: labelled goals per GAN training")
    p_success: float = Field(
        0.3, ge=0.0, le=1.0, description="p_success: share of goals replayed from the buffer"
    )
    rollouts_per_goal: int = Field(2, ge=1, description="episodes per goal for its label")
    r_min: float = Field(0.25, ge=0.0, le=1.0, description="R_min: lower GOID success rate")
    r_max: float = Field(0.75, ge=0.0, le=1.0, description="R_max: upper GOID success rate")
    generator_layers: list[PositiveInt] = Field([256, 256], description="generator hidden sizes")
    discriminator_layers: list[PositiveInt] = Field(
        [128, 128], description="discriminator hidden sizes"
    )
    noise_dim: int | None = Field(None, ge=1, description="size of z (default: context dim)")
    gan_steps: int = Field(250, ge=1, description="GAN training steps per update")
    pretrain_steps: int = Field(500, ge=0, description="GAN steps of the pretraining")
    pretrain_samples: int = Field(1000, ge=1, description="initial contexts to pretrain on")
    batch_size: int = Field(64, ge=1, description="GAN minibatch size")
    lr: float = Field(1e-3, gt=0.0, description="RMSprop learning rate of both networks")
    buffer_distance: float = Field(
        0.01,
        ge=0.0,
        description="min distance (share of the box diagonal) between buffer goals",
    )
    value: Literal["success"] = Field(
        "success", description="episode value labelled: GoalGAN labels success rates"
    )
    replay: Literal["once", "labelled"] = Field(
        "once",
        description="a replayed goal: played once, unlabelled (once: the reference code) or "
        "rollouts_per_goal times and labelled like a generated goal (labelled)",
    )
    gan: Literal["reference", "plain"] = Field(
        "reference",
        description="reference: the reference code's GAN (Xavier init, LeakyReLU(0.1) D on "
        "normalised goals, one D step on labelled and generated goals together, G on the same "
        "z); plain: torch's init, ReLU D on raw goals, separate D passes, fresh z",
    )


class GoalGAN(Curriculum[GoalGANParams]):
    """Least-squares GoalGAN with GOID labels and a success-buffer replay."""

    display_name = "GoalGAN"
    uses_target = False  # never reads ctx.target
    state_fields = (
        *("generator", "discriminator", "g_opt", "d_opt", "n_trainings", "_log"),  # the GAN
        # the goals: mastered, queued, awaiting their rollouts, replayed once, labelled
        *("success_buffer", "queue", "pending", "replayed", "goals", "labels"),
    )

    def __init__(self, params: GoalGANParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        space = ctx.space
        self.range = space.high - space.low
        self.noise_dim = params.noise_dim or space.dim
        d_sizes = [space.dim, *params.discriminator_layers, 1]
        with seeded_torch(self.rng):
            if params.gan == "reference":
                self.generator = GoalGenerator(
                    self.noise_dim, params.generator_layers, space.low, space.high, self.range
                )
                self.discriminator: nn.Module = NormalisedInput(
                    mlp(d_sizes, LeakyReLU01), space.low, space.high
                )
                xavier_init(self.generator)
                xavier_init(self.discriminator)
            else:
                self.generator = GoalGenerator(
                    self.noise_dim, params.generator_layers, space.low, space.high
                )
                self.discriminator = mlp(d_sizes)
        self._train_gan = train_lsgan_reference if params.gan == "reference" else train_lsgan
        self.g_opt = LeanRMSprop(self.generator.parameters(), lr=params.lr)
        self.d_opt = LeanRMSprop(self.discriminator.parameters(), lr=params.lr)
        self.success_buffer = np.zeros((0, space.dim))
        self.queue: list[np.ndarray] = []  # goals still to hand out (each rollouts_per_goal times)
        self.pending: dict[tuple, list[float]] = {}  # goal -> successes so far
        self.replayed: dict[tuple, int] = {}  # replay: once: goal -> episodes handed out
        self.goals: list[np.ndarray] = []  # labelled goals since the last GAN training
        self.labels: list[float] = []
        self.n_trainings = 0
        self._log: list[dict[str, Any]] = []
        if params.pretrain_steps > 0:
            init = ctx.initial("particles").sample(params.pretrain_samples, self.rng)
            self._train_gan(
                self.generator,
                self.discriminator,
                self.g_opt,
                self.d_opt,
                space.project(init),
                np.ones(len(init)),
                params.pretrain_steps,
                params.batch_size,
                self.noise_dim,
                self.rng,
            )

    # ------------------------------------------------------------------ sampling
    def _new_goals(
        self, n: int, rng: np.random.Generator, p_replay: float | None = None
    ) -> np.ndarray:
        """n goals: success-buffer replays (probability ``p_replay``, default p_success) or
        G(z), plus noise."""
        p = self.params
        p_replay = p.p_success if p_replay is None else p_replay
        goals = self._generate(n, rng)
        if len(self.success_buffer):
            replay = rng.random(n) < p_replay
            if replay.any():
                goals[replay] = self.success_buffer[
                    rng.integers(len(self.success_buffer), size=int(replay.sum()))
                ]
        return self._noisy(goals, rng)

    def _generate(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n goals G(z), z ~ N(0, I)."""
        z = torch.as_tensor(rng.standard_normal((n, self.noise_dim)), dtype=torch.float32)
        with torch.no_grad(), single_threaded(blas=False):
            return self.generator(z).numpy().astype(float)

    def _noisy(self, goals: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """goals + N(0, (delta_noise * range)^2), clipped to the box; goals: (n, d)."""
        goals = goals + rng.standard_normal(goals.shape) * (self.params.delta_noise * self.range)
        return self.ctx.space.project(goals)

    def sample(self, n: int) -> np.ndarray:
        if self.params.replay == "once":
            return self._sample_replaying_once(n)
        out: list[np.ndarray] = []
        while len(out) < n:
            if not self.queue:
                fresh = self._new_goals(max(1, n - len(out)), self.rng)
                for g in fresh:
                    self.queue.extend([g.copy() for _ in range(self.params.rollouts_per_goal)])
            out.append(self.queue.pop(0))
        return np.stack(out)

    def _sample_replaying_once(self, n: int) -> np.ndarray:
        """The reference code's sampling: when no generated goal waits for a rollout, replay a
        mastered goal (probability p_success) for one episode, or generate one and queue it
        for rollouts_per_goal episodes."""
        p = self.params
        out: list[np.ndarray] = []
        while len(out) < n:
            if self.queue:
                out.append(self.queue.pop(0))
            elif len(self.success_buffer) and self.rng.random() < p.p_success:
                goal = self.success_buffer[self.rng.integers(len(self.success_buffer))]
                goal = self._noisy(goal[None], self.rng)[0]
                key = self._key(goal)
                self.replayed[key] = self.replayed.get(key, 0) + 1
                out.append(goal)
            else:
                goal = self._noisy(self._generate(1, self.rng), self.rng)[0]
                out.append(goal)
                self.queue.extend([goal.copy() for _ in range(p.rollouts_per_goal - 1)])
        return np.stack(out)

    # ------------------------------------------------------------------ learning
    @staticmethod
    def _key(c: np.ndarray) -> tuple:
        return tuple(np.round(np.asarray(c, dtype=float), 9).tolist())

    def observe(self, batch: EpisodeBatch) -> None:
        p = self.params
        for c, s in zip(batch.contexts, batch.successes, strict=True):
            key = self._key(c)
            if key in self.replayed:  # replay: once: played, never labelled
                self.replayed[key] -= 1
                if self.replayed[key] == 0:
                    del self.replayed[key]
                continue
            runs = self.pending.setdefault(key, [])
            runs.append(float(s))
            if len(runs) < p.rollouts_per_goal:
                continue
            del self.pending[key]
            rate = float(np.mean(runs))
            goal = np.asarray(c, dtype=float)
            self.goals.append(goal)
            self.labels.append(float(goid_labels(np.array([rate]), p.r_min, p.r_max)[0]))
            if rate > p.r_max:
                self._add_success(goal)
            if len(self.goals) >= p.n_rollout:
                self._train()

    def _add_success(self, goal: np.ndarray) -> None:
        min_dist = self.params.buffer_distance * float(np.linalg.norm(self.range))
        if len(self.success_buffer):
            dist, _ = cKDTree(self.success_buffer).query(goal, k=1)
            if dist <= min_dist:
                return
        self.success_buffer = np.concatenate([self.success_buffer, goal[None]])

    def _train(self) -> None:
        p = self.params
        labels = np.asarray(self.labels)
        entry: dict[str, Any] = {"goals": len(labels), "good": int(labels.sum()), "trained": False}
        # Without a single good goal the discriminator would only learn "everything is bad".
        if labels.any():
            d_loss, g_loss = self._train_gan(
                self.generator,
                self.discriminator,
                self.g_opt,
                self.d_opt,
                np.stack(self.goals),
                labels,
                p.gan_steps,
                p.batch_size,
                self.noise_dim,
                self.rng,
            )
            entry.update(trained=True, d_loss=d_loss, g_loss=g_loss)
            self.n_trainings += 1
        self._log.append(entry)
        self.goals, self.labels = [], []

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        log, self._log = self._log, []
        return {
            "trainings": log,
            "labelled_since_training": len(self.goals),
            "pending_goals": len(self.pending),
            "success_buffer": int(len(self.success_buffer)),
        }

    # ------------------------------------------------------------------ io
    def replay_share(self) -> float:
        """The share of episodes that play a replayed goal (once the success buffer holds
        one): p_success under ``replay: labelled``; under ``replay: once`` a replay is one
        episode and a generated goal rollouts_per_goal, so p / (p + k (1 - p))."""
        p, k = self.params.p_success, self.params.rollouts_per_goal
        if self.params.replay == "labelled" or p == 0.0:
            return p
        return p / (p + k * (1.0 - p))

    def snapshot(self) -> Snapshot:
        # Fresh goals, not sample(): that would hand out (and so move) the queued ones. Each is
        # a replay with the share episodes have, so the snapshot shows what is played.
        return Snapshot(
            particles=self._new_goals(
                self.snapshot_samples, self.snapshot_rng(), self.replay_share()
            ),
            extra={"success_buffer": self.success_buffer.copy()},
        )

    def episodes_abandoned(self) -> None:
        """The loop reset every slot: goals waiting for a rollout that was cut off are dropped
        rather than kept waiting forever (under ``replay: once`` with their queued copies,
        whose episodes could no longer complete a label)."""
        self.pending.clear()
        self.replayed.clear()
        if self.params.replay == "once":
            self.queue.clear()

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        # A checkpoint without 'replayed' is sprl 0.1's GoalGAN, which had neither option.
        if "replayed" not in state:
            if (self.params.replay, self.params.gan) != ("labelled", "plain"):
                raise ConfigError(
                    "this GoalGAN checkpoint was trained before its `replay` and `gan` "
                    "parameters existed, as `replay: labelled` and `gan: plain`; to resume it, "
                    "set both under curriculum.params in the run's config.yaml."
                )
            state = {**state, "replayed": {}}
        trained_reference = any(str(k).startswith("net.") for k in state["discriminator"])
        if trained_reference != (self.params.gan == "reference"):
            raise ConfigError(
                f"this GoalGAN checkpoint was trained with `gan: "
                f"{'reference' if trained_reference else 'plain'}`, not `gan: "
                f"{self.params.gan}`; set that under curriculum.params in the run's config.yaml "
                "to resume it."
            )
        super().load_state_dict(state)
