"""Supervised fine-tuning by behaviour cloning on a demonstration dataset: the policy's own ``sft_loss``
(cross-entropy over bins for discrete, flow matching for flow), Optax AdamW with warm-up + cosine decay and
gradient clipping; ``log_every`` steps run as one jitted ``lax.scan`` on device. Optionally an exponential
moving average of the weights (``ema_decay`` > 0) is kept and returned instead of the raw weights: closed-loop
success of these small policies swings by 10-25 points between checkpoints 500 steps apart (see
docs/RESULTS.md), and averaging the weights is the usual remedy in behaviour cloning."""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from t2vla_jax import demos as demos_lib


@struct.dataclass
class SFTState:
    params: dict
    opt_state: optax.OptState
    rng: jax.Array
    step: jax.Array
    ema_params: dict | None = None  # None when the weight average is off


def ema_update(ema, params, step, decay: float):
    """One step of the weight average. The decay ramps up as (1 + step) / (10 + step) towards ``decay`` so
    the average does not stay anchored to the random initial weights early in training."""
    d = jnp.minimum(decay, (1.0 + step) / (10.0 + step))
    return optax.incremental_update(params, ema, step_size=1.0 - d)


def make_optimizer(lr: float, weight_decay: float, warmup: int, total_steps: int, grad_clip: float = 1.0):
    schedule = optax.warmup_cosine_decay_schedule(0.0, lr, max(warmup, 1), max(total_steps, warmup + 1),
                                                  end_value=lr * 0.05)
    return optax.chain(optax.clip_by_global_norm(grad_clip), optax.adamw(schedule, weight_decay=weight_decay))


def shift_augment(images, rng, pad: int = 2):
    """Random translations of up to ``pad`` pixels (edge-padded), the usual BC image augmentation."""
    b, h, w, _ = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offs = jax.random.randint(rng, (b, 2), 0, 2 * pad + 1)
    crop = lambda im, o: jax.lax.dynamic_slice(im, (o[0], o[1], 0), (h, w, im.shape[-1]))  # noqa: E731
    return jax.vmap(crop)(padded, offs)


def make_sft_step(policy, optimizer, stats, batch_size: int, augment_px: int = 2, ema_decay: float = 0.0,
                  objects_norm=None, object_frame: str = "world"):
    def loss_fn(params, batch):
        return policy.sft_loss(params, batch)

    def one(state: SFTState, dev):
        rng, k_batch, k_aug, k_loss = jax.random.split(state.rng, 4)
        batch = demos_lib.sample_batch(dev, stats, k_batch, batch_size, policy.horizon, objects_norm, object_frame)
        if augment_px:
            batch["obs"]["image"] = shift_augment(batch["obs"]["image"], k_aug, augment_px)
        batch["rng"] = k_loss
        loss, grads = jax.value_and_grad(loss_fn)(state.params, batch)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        ema = ema_update(state.ema_params, params, state.step, ema_decay) if ema_decay > 0 else None
        return SFTState(params, opt_state, rng, state.step + 1, ema), loss

    return one


def train(policy, data: dict, *, steps: int, batch_size: int, lr: float, weight_decay: float, warmup: int,
          log_every: int, seed: int, augment_px: int = 2, on_log=None, on_params=None, params=None,
          ema_decay: float = 0.0, object_frame: str = "world", params_every: int | None = None):
    """Behaviour cloning for ``steps`` steps; returns (params, losses per step (np.ndarray)). With
    ``ema_decay`` > 0 the returned (and ``on_params``') weights are the moving average of the weights.

    ``on_log(step, mean_loss, steps_per_s)`` is called every ``log_every`` steps (logging, progress);
    ``on_params(step, params)`` every ``params_every`` steps (a multiple of ``log_every``; default
    ``log_every``) and after the last, and training stops early if it returns True (calibration).
    ``object_frame``: the frame of the auxiliary object target, when the policy has one
    (demos.OBJECT_FRAMES; policy.object_frame).
    ``augment_px``: random image shifts of up to that many pixels (0: none). A shift moves every object
    in the image while the proprio (the gripper's true position) stays, so it blurs where an object is
    relative to the gripper by about as many pixels (experiments/LOG.md, "Larger images and keypoints").
    """
    stats = demos_lib.action_stats(data)
    # The auxiliary object-position loss (policy.object_aux > 0) needs the dataset's object positions.
    objects_norm = demos_lib.object_norm(data, object_frame) if getattr(policy, "object_aux", 0.0) > 0 else None
    keys = ("image", "proprio", "instruction", "action", "length") + (("objects",) if objects_norm is not None else ())
    keys += ("wrist_image",) if "wrist_image" in data else ()
    dev = {k: jnp.asarray(data[k]) for k in keys}
    rng = jax.random.PRNGKey(seed)
    k_init, k_train = jax.random.split(rng)
    obs_spec = {"image": (data["image"].shape[2:], jnp.uint8), "proprio": ((data["proprio"].shape[-1],), jnp.float32),
                "instruction": ((data["instruction"].shape[-1],), jnp.int32)}
    if "wrist_image" in data:  # the shift augmentation leaves it: it moves with the gripper
        obs_spec["wrist_image"] = (data["wrist_image"].shape[2:], jnp.uint8)
    if params is None:
        params = policy.init(k_init, obs_spec)
    optimizer = make_optimizer(lr, weight_decay, warmup, steps)
    if not 0.0 <= ema_decay < 1.0:
        raise ValueError(f"ema_decay must be in [0, 1) (0 = off), got {ema_decay}")
    state = SFTState(params, optimizer.init(params), k_train, jnp.int32(0), params if ema_decay > 0 else None)
    if not isinstance(augment_px, int) or isinstance(augment_px, bool) or augment_px < 0:
        raise ValueError(f"augment_px must be an integer >= 0 (0 = no shift augmentation), got {augment_px!r}")
    params_every = log_every if params_every is None else params_every
    if params_every < 1 or params_every % log_every:
        raise ValueError(f"params_every must be a positive multiple of log_every ({log_every}), got {params_every}")
    one = make_sft_step(policy, optimizer, stats, batch_size, augment_px, ema_decay, objects_norm, object_frame)

    @functools.partial(jax.jit, static_argnums=2)
    def block(state, dev, length):
        return jax.lax.scan(lambda s, _: one(s, dev), state, None, length=length)

    losses = []
    done = 0
    while done < steps:
        n = min(log_every, steps - done)  # a shorter last block compiles once more, but runs exactly `steps`
        t0 = time.time()
        state, loss = block(state, dev, n)
        loss = np.asarray(loss)
        losses.append(loss)
        done += n
        if on_log is not None:
            on_log(done, float(loss.mean()), n / max(time.time() - t0, 1e-9))
        if on_params is not None and (done % params_every == 0 or done == steps) and on_params(done, _weights(state)):
            break
    return _weights(state), (np.concatenate(losses) if losses else np.zeros((0,)))


def _weights(state: SFTState):
    return state.params if state.ema_params is None else state.ema_params
