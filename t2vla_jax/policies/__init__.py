"""VLA policies behind one protocol (``base.Policy``); the trainer depends on nothing else."""

from t2vla_jax.policies.base import Policy, SampleAux  # noqa: F401


def make_policy(cfg, vocab_size: int | None = None):
    """The policy a ``config.PolicyConfig`` names (vocabulary: the suites' word-level tokenizer)."""
    from envs import tokenizer
    from t2vla_jax.policies.discrete import DiscretePolicy
    from t2vla_jax.policies.flow import FlowPolicy

    vocab = vocab_size or max(64, len(tokenizer.vocabulary()))
    if cfg.kind == "discrete":
        return DiscretePolicy(horizon=cfg.horizon, action_dim=7, n_bins=cfg.n_bins, size=cfg.size, vocab_size=vocab,
                              keypoints=cfg.keypoints, decode=cfg.decode or "argmax", decode_sigma=cfg.decode_sigma,
                              object_aux=cfg.object_aux, execute=cfg.execute)
    if cfg.kind == "flow":
        return FlowPolicy(horizon=cfg.horizon, action_dim=7, denoise_steps=cfg.denoise_steps,
                          noise_level=cfg.noise_level, size=cfg.size, vocab_size=vocab,
                          keypoints=cfg.keypoints, object_aux=cfg.object_aux, execute=cfg.execute,
                          expert=cfg.flow_expert, confidence=cfg.flow_confidence,
                          confidence_draws=cfg.flow_confidence_draws,
                          confidence_bandwidth=cfg.flow_confidence_bandwidth)
    raise ValueError(f"policy.kind must be one of ['discrete', 'flow'], got {cfg.kind!r}")
