"""Does a base policy know where the object is? Two probes on the fixed evaluation states at reset.

For every task that starts with ``pick_place A``, at each of its evaluation initial states:
  pixels    the same regression from the raw image (a control: the position is in the pixels);
  features  ridge regression (5-fold cross-validated R^2) from the backbone's output features
            (the action head's input, mean over query tokens) to A's xy on the table;
  tokens    the same from all query tokens side by side (a position carried by a few tokens, which
            the mean would dilute, shows here);
  actions   R^2 of the greedy first chunk's summed xy motion against A's xy, per axis, by least
            squares on A's xy (how much of where the policy first heads is explained by where A is).

An R^2 near 0 means the policy's first move does not depend on where the object is.

    python -m experiments.position_probe --base bases/goal_discrete_full --inits 50
"""
import argparse
import json
import os

import t2vla_jax  # noqa: F401  (JAX set-up first)
from experiments.base_loading import pick_place_tasks
from t2vla_jax.bases import load_standalone as load_base


def ridge_cv_r2(x, y, alpha=1.0, folds=5):
    """Cross-validated R^2 (pooled over folds, per output column) of ridge regression x -> y."""
    import numpy as np

    n = len(x)
    idx = np.arange(n) % folds
    pred = np.zeros_like(y)
    for f in range(folds):
        tr, te = idx != f, idx == f
        mu_x, mu_y = x[tr].mean(0), y[tr].mean(0)
        xt = x[tr] - mu_x
        w = np.linalg.solve(xt.T @ xt + alpha * np.eye(x.shape[1]), xt.T @ (y[tr] - mu_y))
        pred[te] = (x[te] - mu_x) @ w + mu_y
    return 1.0 - ((y - pred) ** 2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True)
    p.add_argument("--inits", type=int, default=50)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not 5 <= args.inits <= 50:
        p.error(f"--inits must be in 5..50 (5-fold cross-validation), got {args.inits}")
    _, policy, env, params, stats = load_base(args.base)
    ta = env.task_arrays
    picks = pick_place_tasks(env)
    tasks = jnp.asarray(np.repeat(picks, args.inits), jnp.int32)
    inits = jnp.asarray(np.tile(np.arange(args.inits), len(picks)), jnp.int32)

    @jax.jit
    def probe(params):
        state = jax.vmap(env.reset_to)(jax.random.split(jax.random.PRNGKey(0), tasks.shape[0]), tasks, inits)
        pos = jax.vmap(lambda d: env.entity_state(d)[0])(state.pipeline_state)  # (N, n_ent, 3)
        tokens = _backbone_features(policy, params, state.obs)
        chunk = stats.denormalize(policy.greedy(params, state.obs))  # (N, H, 7) env actions
        return pos, tokens, chunk[:, :, :2].sum(1), state.obs["image"]

    pos, tokens, move, image = (np.asarray(x) for x in probe(params))
    feat, tokens = tokens.mean(1), tokens.reshape(len(tokens), -1)
    pixels = image.reshape(len(image), -1).astype(np.float64) / 255.0
    result = {"base": args.base, "inits": args.inits, "tasks": {}}
    print("| task | pixels -> object xy, R^2 (x, y) (control) | features -> object xy | tokens -> object xy "
          "| first chunk's xy motion ~ object xy |")
    print("| --- | --- | --- | --- | --- |")
    for k, t in enumerate(picks):
        sl = slice(k * args.inits, (k + 1) * args.inits)
        a = int(ta["plan_a"][t, 0])
        y = pos[sl, a, :2]
        r2_feat = ridge_cv_r2(feat[sl].astype(np.float64), y.astype(np.float64))
        r2_pix = ridge_cv_r2(pixels[sl], y.astype(np.float64))
        r2_tok = ridge_cv_r2(tokens[sl].astype(np.float64), y.astype(np.float64))
        xa = np.c_[y, np.ones(len(y))]
        coef, *_ = np.linalg.lstsq(xa, move[sl], rcond=None)
        r2_act = 1.0 - ((move[sl] - xa @ coef) ** 2).sum(0) / ((move[sl] - move[sl].mean(0)) ** 2).sum(0)
        name = env.suite.tasks[t].name
        result["tasks"][name] = {"pixels_r2": r2_pix.round(3).tolist(), "features_r2": r2_feat.round(3).tolist(),
                                 "tokens_r2": r2_tok.round(3).tolist(), "actions_r2": r2_act.round(3).tolist()}
        print(f"| {name} | {r2_pix[0]:.2f}, {r2_pix[1]:.2f} | {r2_feat[0]:.2f}, {r2_feat[1]:.2f} | {r2_tok[0]:.2f}, {r2_tok[1]:.2f} | {r2_act[0]:.2f}, {r2_act[1]:.2f} |")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


def _backbone_features(policy, params, obs):
    """The backbone's output (B, n_queries, width): the flow net exposes it as ``encode``; the discrete
    net builds its backbone inline, so its output is captured as an intermediate."""
    from t2vla_jax.policies.backbone import Backbone

    net = policy.network
    if hasattr(net, "encode"):
        return net.apply(params, obs, method=net.encode)
    _, state = net.apply(params, obs, capture_intermediates=lambda m, _: isinstance(m, Backbone))
    return state["intermediates"]["Backbone_0"]["__call__"][0]


if __name__ == "__main__":
    main()
