"""The ``ttrl`` stage: T²VLA test-time RL from a base, as a loop over the jitted epoch (``ttrl.Trainer``)
with what happens between epochs as callbacks, in the manner of Brax's ``progress_fn``: the run record
(``runlog.TTRLRecord``), the evaluation cadence (``eval.every``), the checkpoint cadence
(``ttrl.checkpoint_every``) and the console. The epoch itself never returns data here for the loop to act
on beyond its metrics and the rollouts' record."""

from __future__ import annotations

import dataclasses
import time

from t2vla_jax.stages import make_env, progress_bar, say


class RunStopped(RuntimeError):
    """The run stopped on a non-finite value; the last good checkpoint is kept."""


class NonFiniteEpoch(RuntimeError):
    def __init__(self, epoch: int):
        super().__init__(epoch)
        self.epoch = epoch


def train_loop(epoch_fn, state, start: int, epochs: int, callbacks=()):
    """Epochs ``start + 1 .. epochs`` of ``epoch_fn(state) -> (state, metrics, extras)``; after each,
    every ``callback(epoch, state, metrics, extras, seconds)`` in order (``epoch`` 1-based, metrics on the
    host). An epoch whose ``finite`` flag is off raises ``NonFiniteEpoch`` before its state is kept."""
    import jax

    for epoch in range(start, epochs):
        t0 = time.time()
        new_state, metrics, extras = epoch_fn(state)
        metrics = jax.device_get(metrics)
        seconds = time.time() - t0
        if not bool(metrics["finite"]):
            raise NonFiniteEpoch(epoch)
        state = new_state
        for callback in callbacks:
            callback(epoch + 1, state, metrics, extras, seconds)
    return state


@dataclasses.dataclass
class Programs:
    """What the stage runs: the policy, the base's parameters and statistics, the trainer and evaluators;
    ``ahead`` is the ``precompile.Prepared`` they come from, or None when built here."""

    policy: object
    params: object
    stats: object
    trainer: object
    evaluator: object
    sampler: object | None
    ahead: object | None = None


def build_programs(cfg, env, prepared=None) -> Programs:
    """The stage's programs; those compiled ahead (``precompile.Prepared``) when they were built for this
    base's action statistics, else fresh ones (compiled at their first call)."""
    import jax

    from t2vla_jax import bases, evaluate, reports, ttrl
    from t2vla_jax.policies import make_policy

    policy = prepared.policy if prepared is not None else make_policy(cfg.policy)
    params, stats, _ = bases.load(cfg, policy)
    if prepared is not None:
        if prepared.matches(stats):
            prepared.adopt(stats)
            reports.mark_compiled(prepared.evaluator)
            return Programs(policy, params, stats, prepared.trainer, prepared.evaluator, prepared.sampler, prepared)
        say("[ttrl] the base's constant action dimensions are not those the stage's programs were compiled for: "
            "compiling them again")
    mesh = ttrl.default_mesh() if len(jax.devices()) > 1 else None
    evaluator, sampler = evaluate.run_evaluators(cfg, env, policy, stats)
    return Programs(policy, params, stats, ttrl.Trainer(cfg, env, policy, stats, mesh=mesh), evaluator, sampler)


def run_ttrl(cfg, prepared=None):
    """The TTRL stage; ``prepared`` (``precompile.start``) holds its programs compiled ahead."""
    from t2vla_jax import reports, rundir
    from t2vla_jax.checkpoint import TrainCheckpoints
    from t2vla_jax.runlog import TTRLRecord

    env = make_env(cfg)
    if cfg.ttrl.horizon == "first_success" and cfg.reward.mode != "env_success":
        say("[ttrl] WARNING: ttrl.horizon=first_success cuts every rollout at the env's first success: the "
            "self-reward then reads success (a leak, for measuring the paper-literal setup only)")
    p = build_programs(cfg, env, prepared)
    prepared = p.ahead
    state = p.trainer.init_state(p.params, cfg.seed)
    ckpts = TrainCheckpoints(rundir.checkpoints_dir(cfg), keep=cfg.ttrl.keep_checkpoints, warn=say)
    host = {"evals": []}
    start = 0
    if cfg.resume and ckpts.latest() is not None:
        state, host = ckpts.restore(state)  # the latest that restores; damaged newer ones are set aside
        start = int(state.epoch)
        say(f"[ttrl] resumed from epoch {start} ({ckpts.directory})")
    elif cfg.resume:
        say("[ttrl] resume=true but no checkpoint yet: starting from the base policy")
    if rundir.main_process() and (start == 0 or rundir.read_fingerprint(cfg) is None):
        rundir.write_fingerprint(cfg)  # what a later resume=true is checked against
    record = TTRLRecord(cfg, start)
    epochs, every = cfg.ttrl.epochs, cfg.eval.every

    def evaluate_at(epoch, st):
        s = reports.evaluate_and_write(cfg, env, st.params, f"epoch_{epoch:04d}", p.evaluator,
                                       videos=epoch in (0, epochs), sampler=p.sampler)
        entry = {"epoch": epoch, "success": s["overall"]["rate"], "ci95": s["overall"]["ci95"],
                 "episodes": s["episodes"]}
        if "sampled" in s:
            entry.update(sampled=s["sampled"]["overall"]["rate"], sampled_ci95=s["sampled"]["overall"]["ci95"])
        host["evals"] = [e for e in host["evals"] if e["epoch"] != epoch] + [entry]
        record.evaluation(entry)
        say(reports.eval_line(f"epoch {epoch}" if epoch else "before (epoch 0)", s))

    def evaluation_cadence(epoch, st, metrics, extras, seconds):
        if (every and epoch % every == 0) or epoch == epochs:
            evaluate_at(epoch, st)

    def checkpoint_cadence(epoch, st, metrics, extras, seconds):
        if epoch % cfg.ttrl.checkpoint_every == 0 or epoch == epochs:
            ckpts.save(epoch, st, host)

    bar = progress_bar(cfg, epochs, f"ttrl {cfg.reward.mode}")
    bar.update(start)

    def console(epoch, st, metrics, extras, seconds):
        if not cfg.progress:  # no bar: one line an epoch, so the run is not silent
            say(f"[ttrl] epoch {epoch}/{epochs}: train success {metrics['train_success']:.2f}, reward "
                f"{metrics['reward']:.3f}, confidence {metrics['confidence']:.2f}, {seconds:.0f} s")
        ev = host["evals"][-1]["success"] if host["evals"] else float("nan")
        bar.update(1)
        bar.set_postfix(train=f"{metrics['train_success']:.2f}", r=f"{metrics['reward']:.3f}",
                        c=f"{metrics['confidence']:.2f}", eval=f"{ev:.2f}", s=f"{seconds:.1f}")

    def record_epoch(epoch, st, metrics, extras, seconds):
        record.epoch(epoch, metrics, extras, seconds)

    try:
        if prepared is not None:
            t0 = time.time()
            prepared.wait_evaluators()
            waited = time.time() - t0
        if start == 0:
            evaluate_at(0, state)
        if start < epochs and prepared is not None:
            t0 = time.time()
            prepared.wait_epoch()
            waited += time.time() - t0
            # the time the stage spent waiting for the programs compiled beside SFT: on the main job's path
            say(f"[ttrl] epochs {start + 1}-{epochs} (the epoch compiled while SFT trained; waited {waited:.0f} s "
                f"for the background compilation) ...")
        elif start < epochs:  # the first call of the jitted epoch compiles it before it runs
            say(f"[ttrl] compiling the epoch (first call, ~1 min on CPU, less from the compilation cache), then "
                f"epochs {start + 1}-{epochs} ...")
        state = train_loop(p.trainer.epoch, state, start, epochs,
                           [record_epoch, evaluation_cadence, checkpoint_cadence, console])
    except NonFiniteEpoch as e:
        last = ckpts.latest()
        raise RunStopped(f"non-finite reward, advantage, loss or gradient at epoch {e.epoch}: the run stopped "
                         f"without saving it; the last good checkpoint is "
                         f"{'epoch ' + str(last) if last is not None else 'none (the base policy)'} in "
                         f"{ckpts.directory}") from None
    finally:
        bar.close()
        record.close()
        ckpts.close()
    result, r = record.finish(host["evals"])
    say(reports.before_after(cfg, host["evals"], r))
    return state, result
