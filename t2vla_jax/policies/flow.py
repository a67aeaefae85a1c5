"""Flow-matching VLA (pi0 style): an action expert denoises a chunk (H, A) in K Euler steps, conditioned
on the shared backbone's per-step features.

Convention: t is the noise level, x_t = (1 - t) * action + t * noise, the network predicts the velocity
v = noise - action, and the ODE runs from t = 1 (noise) to t = 0 (action) on t_k = 1 - k / K.

For RL one denoising step per chunk is stochastic (Flow-SDE, as in Flow-GRPO / piRL / RLinf): with
sigma_t = a * sqrt(t / (1 - t)) and dt = t_{k+1} - t_k < 0,
    mean = x_t + [v + sigma_t^2 / (2 t) * (x_t + (1 - t) v)] * dt,   std = sigma_t * sqrt(-dt),
which keeps the ODE's marginals; its Gaussian log-likelihood summed over (h, d) is the chunk's
log-likelihood (Eq. 4). The stochastic step index is drawn per chunk from 1..K-1 (sigma is infinite at
t = 1) and recorded, with x_k and x_{k+1}, in ``SampleAux``. Evaluation (``greedy``) runs the noiseless
ODE from the noise mean (zeros), so it is deterministic.

Confidence. At sampling time the Eq. 4 term is scored with the same parameters and the same fixed sigma
that drew the step, so x^{k+1} - mean = std * noise and the recorded ``log_prob`` is a function of the
injected noise and the random step index alone: it does not depend on theta or the observation. It is
kept as the trainer's likelihood (``confidence="sde"``); ``chunk_confidence`` gives a policy-dependent
score instead, the log-density at the executed actions of a Gaussian kernel density estimate
(``kde_chunk_loglik``, bandwidth ``confidence_bandwidth``) around reference chunks of the same observation:
``"mode"`` the deterministic greedy chunk (one Gaussian around the mode), ``"draws"``
``confidence_draws`` fresh samples of the policy's own sampling chain.
"""

from __future__ import annotations

import dataclasses
import numbers

import flax.linen as nn
import jax
import jax.numpy as jnp

from t2vla_jax.confidence import gaussian_chunk_loglik, kde_chunk_loglik
from t2vla_jax.policies.backbone import Backbone, BackboneConfig, ObjectHead, object_aux_loss
from t2vla_jax.policies.base import SampleAux, check_execute, dummy_obs


def _time_embedding(t, dim: int = 16):
    freqs = jnp.exp(jnp.linspace(0.0, jnp.log(100.0), dim // 2))
    ang = t[..., None] * freqs
    return jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], -1)


FLOW_EXPERTS = ("mlp", "transformer")
# "sde": the recorded Eq. 4 log_prob; "mode" / "draws": FlowPolicy.chunk_confidence (module docstring)
FLOW_CONFIDENCES = ("sde", "mode", "draws")


class ActionExpert(nn.Module):
    """pi0's action expert in small: the H noisy actions are tokens (action, time and position embeddings)
    that attend to each other and cross-attend to every backbone token (image patches, words, proprio,
    queries) in each of ``layers`` blocks. Unlike the per-step MLP, each action's velocity depends on the
    whole noisy chunk and on the scene tokens directly, not only on its own query feature."""

    width: int
    heads: int
    layers: int
    horizon: int
    action_dim: int

    @nn.compact
    def __call__(self, ctx, valid, x, t):
        """ctx (B, S, W) backbone tokens, valid (B, S), x (B, H, A), t (B,) -> v (B, H, A)."""
        w = self.width
        temb = nn.Dense(w)(nn.gelu(nn.Dense(w)(_time_embedding(t))))
        h = nn.Dense(w)(x) + self.param("action_pos", nn.initializers.normal(0.02), (self.horizon, w)) + temb[:, None]
        cross = nn.make_attention_mask(jnp.ones(h.shape[:2], bool), valid)
        for _ in range(self.layers):
            a = nn.LayerNorm()(h)
            h = h + nn.MultiHeadDotProductAttention(num_heads=self.heads)(a, a)
            a = nn.LayerNorm()(h)
            h = h + nn.MultiHeadDotProductAttention(num_heads=self.heads)(a, ctx, mask=cross)
            a = nn.LayerNorm()(h)
            h = h + nn.Dense(w)(nn.gelu(nn.Dense(4 * w)(a)))
        return nn.Dense(self.action_dim)(nn.LayerNorm()(h))


class _FlowNet(nn.Module):
    cfg: BackboneConfig
    action_dim: int
    object_head: bool = False
    expert: str = "mlp"

    def setup(self):
        self.backbone = Backbone(self.cfg)
        d = self.cfg.dims
        w = d["width"]
        if self.expert == "mlp":  # the parameter names every base made before the option has
            self.hidden = [nn.Dense(w), nn.Dense(w)]
            self.out = nn.Dense(self.action_dim)
        else:
            self.action_expert = ActionExpert(w, d["heads"], max(2, d["layers"] // 2), self.cfg.n_queries,
                                              self.action_dim)
        if self.object_head:
            self.objects = ObjectHead()

    def encode(self, obs):
        """What the velocity reads: (B, H, W) query features (mlp), or (every token, valid) (transformer)."""
        if self.expert == "mlp":
            return self.backbone(obs)
        return self.backbone(obs, all_tokens=True)

    def velocity(self, feat, x, t):
        """feat from ``encode``, x (B, H, A), t (B,) -> v (B, H, A)."""
        if self.expert != "mlp":
            return self.action_expert(feat[0], feat[1], x, t)
        temb = jnp.broadcast_to(_time_embedding(t)[:, None], x.shape[:2] + (16,))
        h = jnp.concatenate([feat, x, temb], -1)
        for layer in self.hidden:
            h = nn.gelu(layer(h))
        return self.out(h)

    def __call__(self, obs, x, t):
        """(velocity (B, H, A), predicted object positions (B, OBJECT_DIMS) or None)."""
        feat = self.encode(obs)
        queries = feat if self.expert == "mlp" else feat[0][:, -self.cfg.n_queries:]
        return self.velocity(feat, x, t), (self.objects(queries) if self.object_head else None)


@dataclasses.dataclass(frozen=True)
class FlowPolicy:
    horizon: int = 8
    action_dim: int = 7
    denoise_steps: int = 5
    noise_level: float = 0.5  # a in sigma_t = a * sqrt(t / (1 - t))
    size: str = "tiny"
    vocab_size: int = 64
    keypoints: int = 0  # spatial-softmax keypoint tokens (backbone.SpatialSoftmax)
    object_aux: float = 0.0  # weight of the auxiliary object-position loss in sft_loss (0: no head)
    execute: int | None = None  # actions of each chunk executed before re-planning (None: all; base.executed)
    expert: str = "mlp"  # the velocity network, one of FLOW_EXPERTS (ActionExpert for "transformer")
    # the dimensions whose Gaussian terms the trainer scores (log_prob, entropy, kl); None: all of them
    acted_dims: tuple | None = None
    confidence: str = "sde"  # the chunk confidence, one of FLOW_CONFIDENCES (see chunk_confidence)
    confidence_draws: int = 4  # reference samples of the "draws" confidence
    confidence_bandwidth: float = 0.1  # the kernel std of the "mode" / "draws" confidence

    def __post_init__(self):
        check_execute(self.execute, self.horizon)
        if self.acted_dims is not None and (not self.acted_dims or
                                            any(not 0 <= d < self.action_dim for d in self.acted_dims)):
            raise ValueError(f"acted_dims must be a non-empty tuple of dimensions in 0..{self.action_dim - 1}, "
                             f"got {self.acted_dims!r}")
        if self.expert not in FLOW_EXPERTS:
            raise ValueError(f"policy.flow_expert must be one of {list(FLOW_EXPERTS)}, got {self.expert!r}")
        if not self.object_aux >= 0:
            raise ValueError(f"policy.object_aux must be >= 0 (0: off), got {self.object_aux}")
        if self.denoise_steps < 2:
            raise ValueError(f"policy.denoise_steps must be >= 2 (one step is stochastic), got {self.denoise_steps}")
        if self.noise_level <= 0:
            raise ValueError(f"policy.noise_level must be > 0, got {self.noise_level}")
        if self.confidence not in FLOW_CONFIDENCES:
            raise ValueError(f"policy.flow_confidence must be one of {list(FLOW_CONFIDENCES)}, "
                             f"got {self.confidence!r}")
        if isinstance(self.confidence_draws, bool) or not isinstance(self.confidence_draws, numbers.Integral) \
                or self.confidence_draws < 1:
            raise ValueError(f"policy.flow_confidence_draws must be an integer >= 1, got {self.confidence_draws!r}")
        if not self.confidence_bandwidth > 0:
            raise ValueError(f"policy.flow_confidence_bandwidth must be > 0, got {self.confidence_bandwidth}")
        object.__setattr__(self, "_net", _FlowNet(BackboneConfig(self.size, self.vocab_size, self.horizon, self.keypoints),
                                                  self.action_dim, self.object_aux > 0, self.expert))

    @property
    def executed(self) -> int:
        return check_execute(self.execute, self.horizon)

    def _executed_mask(self):
        """(H, A): the chunk's executed actions in the ``acted_dims``; the Gaussian terms of the others are
        left out of the chunk's log-likelihood, entropy and KL (never executed, or ignored by the env)."""
        dims = jnp.ones((self.action_dim,), bool) if self.acted_dims is None else \
            jnp.isin(jnp.arange(self.action_dim), jnp.asarray(self.acted_dims))
        return (jnp.arange(self.horizon) < self.executed)[:, None] & dims[None]

    @property
    def network(self):
        """The Flax module behind the policy (for tools that inspect its features)."""
        return self._net

    def init(self, rng, obs_spec):
        obs = dummy_obs(obs_spec)
        # one jit: run eagerly, every initializer of a distinct shape compiles on its own (~10 s on CPU)
        return jax.jit(self._net.init)(rng, obs, jnp.zeros((1, self.horizon, self.action_dim)), jnp.ones((1,)))

    def _times(self):
        return 1.0 - jnp.arange(self.denoise_steps + 1) / self.denoise_steps  # t_0 = 1 ... t_K = 0

    def sde_moments(self, x, v, k):
        """Mean and std (B, H, A) of the Flow-SDE transition from step k ((B,) int in 1..K-1) given the
        predicted velocity v at (x, t_k)."""
        t = self._times()[k]
        dt = self._times()[k + 1] - t
        t_ = jnp.minimum(t, 1.0 - 1e-4)[:, None, None]  # sigma is infinite at t = 1 (never the SDE step)
        sigma = self.noise_level * jnp.sqrt(t_ / (1.0 - t_))
        mean = x + (v + sigma**2 / (2.0 * t_) * (x + (1.0 - t_) * v)) * dt[:, None, None]
        std = jnp.broadcast_to(sigma * jnp.sqrt(-dt)[:, None, None], x.shape)
        return mean, std

    def _sde_step(self, params, feat, x, k):
        v = self._net.apply(params, feat, x, self._times()[k], method=_FlowNet.velocity)
        return self.sde_moments(x, v, k)

    def _denoise(self, params, feat, x, rng=None, stochastic_step=None):
        times = self._times()
        chain_k, chain_next = x, x
        for k in range(self.denoise_steps):
            t = jnp.broadcast_to(times[k], x.shape[:1])
            v = self._net.apply(params, feat, x, t, method=_FlowNet.velocity)
            ode = x + v * (times[k + 1] - times[k])
            if stochastic_step is None or k == 0:
                x = ode
                continue
            mean, std = self.sde_moments(x, v, jnp.full(x.shape[:1], k))
            noise = jax.random.normal(jax.random.fold_in(rng, k), x.shape)
            here = (stochastic_step == k)[:, None, None]
            nxt = jnp.where(here, mean + std * noise, ode)
            chain_k = jnp.where(here, x, chain_k)
            chain_next = jnp.where(here, nxt, chain_next)
            x = nxt
        return x, chain_k, chain_next

    def sample(self, params, obs, rng, temperature=1.0):
        """``temperature`` is accepted for the protocol; the exploration noise is ``noise_level``."""
        del temperature
        batch = obs["proprio"].shape[0]
        feat = self._net.apply(params, obs, method=_FlowNet.encode)
        chunk, x_k, x_next, step = self._sample_chain(params, feat, rng, batch)
        aux = SampleAux(x_k=x_k, x_next=x_next, step=step, temperature=jnp.ones((batch,)))
        aux = aux.replace(log_prob=self._loglik(params, feat, aux))
        return chunk, aux

    def _sample_chain(self, params, feat, rng, batch):
        """One draw of the sampling chain on encoded features: (chunk, x_k, x_next, step)."""
        k_noise, k_step, k_sde = jax.random.split(rng, 3)
        x1 = jax.random.normal(k_noise, (batch, self.horizon, self.action_dim))
        step = jax.random.randint(k_step, (batch,), 1, self.denoise_steps)
        chunk, x_k, x_next = self._denoise(params, feat, x1, k_sde, step)
        return chunk, x_k, x_next, step

    def chunk_confidence(self, params, obs, executed, rng):
        """Policy-dependent log-density (B,) of the executed chunks under ``confidence`` ("mode" or "draws").

        obs: a batched obs dict (B, ...); executed: (B, E, A) the executed normalised actions (E =
        ``self.executed``, the first E of each chunk); rng: the key of the "draws" samples (unused by
        "mode"). The reference chunks are the greedy chunk ("mode", M = 1) or ``confidence_draws`` fresh
        samples of the sampling chain from the same observation ("draws"); the executed entries in
        ``_executed_mask`` (the acted dims) are scored by ``kde_chunk_loglik`` with bandwidth
        ``confidence_bandwidth``.
        """
        if self.confidence == "sde":
            raise ValueError("the sde confidence is the recorded log_prob (Eq. 4) and has no separate "
                             "chunk_confidence; set policy.flow_confidence to 'mode' or 'draws'")
        e = self.executed
        executed = jnp.asarray(executed)
        if executed.ndim != 3 or executed.shape[1:] != (e, self.action_dim):
            raise ValueError(f"executed must be (B, {e}, {self.action_dim}), got {executed.shape}")
        if self.confidence == "mode":
            draws = self.greedy(params, obs)[:, None]  # (B, 1, H, A)
        else:
            batch = obs["proprio"].shape[0]
            feat = self._net.apply(params, obs, method=_FlowNet.encode)
            keys = jax.random.split(rng, self.confidence_draws)
            chunks = jax.vmap(lambda k: self._sample_chain(params, feat, k, batch)[0])(keys)  # (M, B, H, A)
            draws = jnp.swapaxes(chunks, 0, 1)
        return kde_chunk_loglik(executed, draws[:, :, :e], self.confidence_bandwidth, self._executed_mask()[:e])

    def _loglik(self, params, feat, aux):
        mean, std = self._sde_step(params, feat, aux.x_k, aux.step)
        # (B, 1): one "token" per chunk
        mask = jnp.broadcast_to(self._executed_mask(), aux.x_next.shape)
        return gaussian_chunk_loglik(aux.x_next, mean, std, mask)[:, None]

    def log_prob(self, params, obs, aux: SampleAux):
        return self._loglik(params, self._net.apply(params, obs, method=_FlowNet.encode), aux)

    def entropy(self, params, obs, aux: SampleAux):
        _, std = self._sde_step(params, self._net.apply(params, obs, method=_FlowNet.encode), aux.x_k, aux.step)
        ent = jnp.where(self._executed_mask(), 0.5 * jnp.log(2 * jnp.pi * jnp.e * std**2), 0.0)
        return jnp.sum(ent, axis=(-2, -1))[:, None]

    def kl(self, params, ref_params, obs, aux: SampleAux):
        """Closed-form KL of the two Gaussians at the stochastic step (same std, different means)."""
        mean_p, std = self._sde_step(params, self._net.apply(params, obs, method=_FlowNet.encode), aux.x_k, aux.step)
        mean_q, _ = self._sde_step(ref_params, self._net.apply(ref_params, obs, method=_FlowNet.encode), aux.x_k,
                                   aux.step)
        kl = jnp.where(self._executed_mask(), jnp.square(mean_p - mean_q) / (2 * std**2), 0.0)
        return jnp.sum(kl, axis=(-2, -1))[:, None]

    def greedy(self, params, obs):
        feat = self._net.apply(params, obs, method=_FlowNet.encode)
        x1 = jnp.zeros((obs["proprio"].shape[0], self.horizon, self.action_dim))
        return self._denoise(params, feat, x1)[0]

    def sft_loss(self, params, batch):
        """Flow-matching loss on demonstrated chunks ``batch['actions']`` (B, H, A); needs ``batch['rng']``;
        with ``object_aux`` > 0, plus that weight times the object-position error (``batch['objects']``)."""
        a = batch["actions"]
        k_t, k_e = jax.random.split(batch["rng"])
        t = jax.random.uniform(k_t, a.shape[:1])
        eps = jax.random.normal(k_e, a.shape)
        x_t = (1.0 - t[:, None, None]) * a + t[:, None, None] * eps
        v, objects = self._net.apply(params, batch["obs"], x_t, t)
        loss = jnp.mean(jnp.square(v - (eps - a)))
        if self.object_aux > 0:
            loss = loss + self.object_aux * object_aux_loss(objects, batch["objects"])
        return loss
