"""Compile the test-time RL stage's programs in a background thread while the SFT stage runs.

On CPU the pipeline's three MJX programs (the experts' demos, the evaluation, the TTRL epoch) each take
20-40 s to trace and compile, and execution uses one core (the deadlock workaround in ``_platform``), so
the second core is idle while SFT trains. Once the demos exist, every input of the TTRL stage but the SFT
weights is known (the action statistics come from the demos; the weights' shapes from ``params_like``), so
the evaluator and the epoch can be lowered and compiled ahead of time from abstract arguments. The
statistics are the programs' argument (``actions.StatsBound``): only their layout (which action dimensions
are constant) is fixed in them. JAX keeps the compiled executables in its in-memory caches, keyed on the
jitted function and the argument types: the stage's first real calls of the *same* function objects then
run without compiling.

``start`` returns the objects the TTRL stage must use (``Prepared``); ``Prepared.matches`` checks that the
stage's base has the layout they were built for and ``adopt`` hands them its statistics (else the stage
builds its own programs and compiles as usual).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import threading

import jax


@dataclasses.dataclass
class Prepared:
    """The TTRL stage's policy, evaluators and trainer, with their compilation under way."""

    policy: object
    stats: object  # actions.ActionStats the programs were built with
    evaluator: object
    sampler: object | None
    trainer: object
    _evaluators_ready: concurrent.futures.Future
    _epoch_ready: concurrent.futures.Future

    def matches(self, stats) -> bool:
        """Whether the programs serve the base's action statistics: the same constant dimensions (the values
        are the programs' arguments, ``actions.StatsBound``)."""
        return self.stats.same_layout(stats)

    def adopt(self, stats) -> None:
        """Run the programs with ``stats`` (``matches(stats)`` must hold)."""
        self.evaluator.stats = stats
        if self.sampler is not None:
            self.sampler.stats = stats
        self.trainer.use_stats(stats)
        self.stats = stats

    def wait_evaluators(self) -> None:
        self._evaluators_ready.result()  # re-raises what failed in the thread

    def wait_epoch(self) -> None:
        self._epoch_ready.result()


def start(cfg, env, stats, obs_spec) -> Prepared | None:
    """Build the TTRL stage's programs for ``cfg`` on ``env`` with ``stats`` and compile them in a thread
    (the evaluators first: the stage calls them first). None on several devices, where the epoch's
    arguments are sharded at the call and an abstract lowering would not be the program that runs."""
    from t2vla_jax import checkpoint, evaluate, ttrl
    from t2vla_jax.policies import make_policy

    if len(jax.devices()) > 1:
        return None
    policy = make_policy(cfg.policy)
    evaluator, sampler = evaluate.run_evaluators(cfg, env, policy, stats)
    trainer = ttrl.Trainer(cfg, env, policy, stats)
    params = checkpoint.params_like(policy, obs_spec)

    def compile_evaluators():
        evaluator.lower(params).compile()
        if sampler is not None:
            sampler.lower(params, cfg.ttrl.temperature, jax.random.PRNGKey(0)).compile()

    def compile_epoch():
        state = jax.eval_shape(lambda p: trainer.init_state(p, cfg.seed), params)
        trainer.epoch.lower(state).compile()

    jobs = [(compile_evaluators, concurrent.futures.Future()), (compile_epoch, concurrent.futures.Future())]

    def work():
        for fn, future in jobs:
            try:
                fn()
                future.set_result(None)
            except BaseException as e:  # handed to the stage, which re-raises it where it waits
                future.set_exception(e)

    # a daemon thread (not an executor's): an interrupted run exits at once instead of waiting for a compile
    threading.Thread(target=work, name="t2vla-precompile", daemon=True).start()
    return Prepared(policy, stats, evaluator, sampler, trainer, jobs[0][1], jobs[1][1])
