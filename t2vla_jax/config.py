"""Run configuration: nested dataclasses, YAML files, ``key.sub=value`` overrides, and validation that
names the field and the allowed values, all before anything is compiled.

A config file holds any subset of the fields below; missing fields keep their defaults. Unknown keys are
errors (a typo must not silently fall back to a default).
"""

from __future__ import annotations

import dataclasses
import math
import os

import yaml

STAGES = ("demos", "sft", "eval", "ttrl", "pipeline")
POLICY_KINDS = ("discrete", "flow")
POLICY_SIZES = ("tiny", "small", "base")
DENOISE_STEPS_RANGE = (2, 64)  # policy.denoise_steps: one step of the chain is the stochastic one
INIT_SOURCES = ("eval", "random")
SCHEDULES = ("cosine", "constant")
# Which fixed initial states a run evaluates on and (ttrl.init_source: eval) trains from: the 50 per task
# that results are reported on, or 50 others (another seed stream) for everything that chooses.
STATE_SETS = ("evaluation", "selection")  # envs.tasks.STATE_SET_OFFSETS
TOKEN_MASKS = ("all", "acted")
CONFIDENCE_TEMPERATURES = ("sampling", "one")
CONFIDENCE_POLICIES = ("current", "reference")


@dataclasses.dataclass
class EnvConfig:
    suite: str = "goal"  # spatial, object, goal, long, or a path to a suite's .yaml file
    tasks: list | None = None  # subset of the suite's task names (null: all ten)
    image_size: int = 32  # camera resolution in pixels (square)
    wrist_camera: bool = False  # a second, downward image from the gripper (obs["wrist_image"])
    max_steps: int | None = None  # cap on every task's horizon (short CPU runs); null: the task's horizon
    # the fixed initial states evaluation uses and test-time RL starts from: "evaluation" (report) or
    # "selection" (choose checkpoints, rules and hyperparameters on these, never on the reported ones)
    states: str = "evaluation"


@dataclasses.dataclass
class PolicyConfig:
    kind: str = "discrete"  # discrete (action tokens, OpenVLA-OFT style) or flow (flow matching, pi0 style)
    size: str = "tiny"  # backbone size: tiny, small or base
    horizon: int = 8  # action chunk length H
    n_bins: int = 256  # discrete only
    # discrete only: greedy decoding rule for evaluation (argmax, smoothed, mean); null = the rule the
    # loaded base was calibrated with (argmax when it records none, or when there is no base yet)
    decode: str | None = None
    decode_sigma: float = 2.0  # discrete only: smoothing width in bins for decode=smoothed
    denoise_steps: int = 5  # flow only
    noise_level: float = 0.5  # flow only: a in sigma_t = a * sqrt(t / (1 - t))
    # flow only: the velocity network, "mlp" (per action step, on its query feature) or "transformer"
    # (pi0-style action expert: the noisy actions attend to each other and to every backbone token)
    flow_expert: str = "mlp"
    # flow only: what c_flow (Eq. 5) averages per chunk. "sde": Eq. 4, the log-likelihood of the stochastic
    # denoising step (at sampling time a function of the injected noise alone); "mode": the executed chunk's
    # Gaussian log-density around the deterministic chunk; "draws": its kernel density among
    # flow_confidence_draws fresh samples (bandwidth flow_confidence_bandwidth, normalised action units)
    flow_confidence: str = "sde"
    flow_confidence_draws: int = 4  # flow_confidence: draws: fresh draws per chunk
    flow_confidence_bandwidth: float = 0.1  # flow_confidence: draws: kernel width in normalised action units
    keypoints: int = 0  # spatial-softmax keypoint tokens of the image encoder (0: patch tokens only)
    # SFT: weight of an auxiliary loss that predicts the plan step's object positions from the backbone's
    # features (0: off, no extra head; > 0 needs demos that record `objects`)
    object_aux: float = 0.0
    # the frame of that target: "world" positions, or "gripper" offsets (object minus end-effector xyz);
    # SFT only, so a base and a later config may differ in it
    object_frame: str = "world"
    # actions of each chunk executed before the policy is asked again (receding horizon; 1..horizon);
    # null = the rule the loaded base was calibrated with (the whole chunk when it records none, or when
    # there is no base yet). Log-probabilities, confidence, KL and the update cover the executed actions.
    execute: int | None = None


@dataclasses.dataclass
class DemosConfig:
    per_task: int = 50  # 1 (the paper's 1-shot) ... 50 (full)
    path: str | None = None  # default: <run_dir>/demos.npz
    hold_steps: int = 16  # steps kept after the expert finishes (it holds still: the policy learns to stop)
    keep_failed: bool = False  # failed expert episodes are dropped by default
    speed_min: float = 0.55  # the experts' per-episode pace factor is drawn from [speed_min, speed_max]
    speed_max: float = 1.0  # (see speed_min)


@dataclasses.dataclass
class SFTConfig:
    steps: int = 2000  # behaviour-cloning steps
    batch_size: int = 64  # chunks per step
    lr: float = 3e-4  # AdamW peak learning rate
    weight_decay: float = 1e-4  # AdamW weight decay
    warmup: int = 100  # linear warm-up steps (then cosine decay)
    log_every: int = 100  # steps per logged loss
    ema_decay: float = 0.0  # moving average of the weights, saved instead of the raw weights (0 = off)
    augment_px: int = 2  # random image shifts of up to this many pixels (0 = off)
    checkpoint: str | None = None  # where the SFT policy goes; default: <run_dir>/sft


@dataclasses.dataclass
class EvalConfig:
    inits: int = 50  # fixed initial states per task (LIBERO: 50)
    every: int = 10  # ttrl: evaluate every N epochs (0: only before and after)
    videos: int = 4  # rollout videos written per evaluation stage (0: none)
    # ttrl: also evaluate the sampling policy (at ttrl.temperature; flow: its noise level) on the same states
    sampled: bool = False
    video_size: int = 96  # pixels of the videos' frames


@dataclasses.dataclass
class RewardConfig:
    # t2vla, local_only, global_only, raw_confidence, consensus, env_success (oracle) or random (control)
    mode: str = "t2vla"
    # mode "consensus": the agreement score rewarded (consensus.CONSENSUS_SCORES): path_dtw (the mean DTW
    # similarity of the end-effector path to the group's others), endpoint_distance, endpoint_density,
    # endpoint_gripper_density (of where the path ends)
    consensus: str = "path_dtw"
    # mode "consensus": who votes (consensus.CONSENSUS_REFERENCES): "group" (the group's other rollouts, which
    # drift with the policy) or "base" (group_size rollouts of the frozen SFT policy from the same start states,
    # rolled out beside the group every epoch: a majority the drift cannot move, for one more rollout batch)
    consensus_reference: str = "group"
    # consensus_reference "base": the temperature the base's voters sample at (discrete policies; null: the
    # group's ttrl.temperature). Below 1 the voters' majority sits nearer the base's greedy path: the lever for
    # tasks whose T = 1 samples mostly fail while greedy decoding succeeds (docs/RESULTS.md).
    consensus_voter_temperature: float | None = None
    fusion: str = "minmax"  # fusion weight w: minmax (Eq. 11), static, max_routing, amf, sigmoid, zscore
    similarity: str = "dtw"  # dtw (Eq. 8) or euclidean
    normalization: str = "per_task"  # action bounds for DTW: per_task (batch + pool) or fixed [-1, 1]
    per_batch_advantage: bool = False  # Eq. 13 over the whole batch instead of per group
    kl_reduce: str = "sum"  # Eq. 12 as written; "mean" divides the KL sum by the effective horizon
    random_p: float = 0.5  # mode "random" (the control arm): each rollout's reward is Bernoulli(random_p)
    # what DTW compares: "actions" (the policy's normalised actions, the paper's) or "ee" (the end-effector
    # path and the gripper command)
    space: str = "actions"
    # when the epoch's local experts enter the pool: before_scoring (Algorithm 1) or after_scoring (the
    # rewards compare with past epochs' experts only; scoring.POOL_INSERTS)
    pool_insert: str = "before_scoring"
    # the advantage ranks the reward's part that the rollouts' effective lengths do not explain (per group,
    # a least-squares residual; grpo.length_neutral_rewards): a self-reward that prefers short rollouts
    # otherwise teaches the policy to stop early (docs/RESULTS.md, "What the self-reward ranks by")
    length_neutral: bool = False


@dataclasses.dataclass
class TTRLConfig:
    # The defaults are the engine settings under which the env-success oracle lifts the 1-shot bases
    # (docs/RESULTS.md, "The trainer's defaults"); configs/paper_ttrl.yaml keeps the paper's.

    epochs: int = 300  # test-time RL epochs (rollouts -> rewards -> update)
    groups: int = 64  # GRPO groups per epoch: (task, initial state) pairs
    group_size: int = 8  # rollouts per group
    temperature: float = 1.0  # discrete sampling temperature (flow uses policy.noise_level)
    init_source: str = "eval"  # groups start from the tasks' fixed states (env.states), or sampled ones
    lr: float = 1e-4  # Adam learning rate of the update
    schedule: str = "constant"  # constant or cosine
    # epochs over which the learning rate rises linearly from 0 (then the schedule). Adam's first steps are
    # sign-like, a full lr per parameter whatever the gradient's signal: without a warmup the first epoch's
    # update moves the policy 5-20x as far as later ones (approx. KL), for random rewards too
    warmup_epochs: int = 0
    weight_decay: float = 0.0  # AdamW weight decay
    clip_low: float = 0.2  # PPO ratio clip below: 1 - clip_low
    clip_high: float = 0.28  # PPO ratio clip above: 1 + clip_high (asymmetric, DAPO)
    # an entropy bonus makes Adam take full-size steps even when no group has a reward spread (every
    # advantage 0): 4 such steps at lr 1e-4 moved the tiny policy by ~0.6 nats per token
    entropy_coef: float = 0.0
    grad_clip: float = 2.0  # global gradient-norm clip
    # PPO's early stop (as in Stable-Baselines3): > 0 skips an epoch's remaining minibatch steps once a
    # minibatch's approximate KL to the rollout policy, measured before its step, passes 1.5 x early_stop_kl. It
    # bounds how many steps an epoch takes, not how far one step goes: on the flow CPU pair at lr 1e-4 a single
    # step already reaches approx. KL ~2.9 (docs/RESULTS.md), where a lower lr or a warmup helps. 0: off (no extra
    # ops compiled)
    early_stop_kl: float = 0.0
    update_epochs: int = 1  # passes over the epoch's rollouts
    minibatches: int = 8  # minibatches per pass
    # one of grpo.LOSS_AGGS: token_mean (DAPO/veRL), seq_sum_mean (Eq. 14), seq_mean_token_mean
    loss_agg: str = "seq_mean_token_mean"
    # which tokens the update, the KL and the confidence score: "all", or "acted": only the dimensions the
    # environment acts on (roll and pitch, constant in the data, are never read by the controller)
    token_mask: str = "acted"
    gripper_sign: bool = True  # discrete policy: score the gripper token as its sign, all the env reads
    kl_coef: float = 0.0  # beta of Eq. 12 (KL penalty to the SFT policy)
    # KL(pi_theta || pi_SFT) per scored token added to the update's loss (veRL's use_kl_loss): its gradient
    # pulls every token toward the SFT policy, where Eq. 12's penalty only reweights whole rollouts
    kl_loss_coef: float = 0.0
    kl_target: float = 0.04  # adaptive_kl: target KL per token
    kl_horizon: float = 10000.0  # adaptive_kl: adaptation horizon in rollouts
    adaptive_kl: bool = False  # adapt beta toward kl_target
    pool_size: int = 5  # K, global experts kept per task (Eq. 7)
    # the effective horizon T_i of self-reward rollouts: robot_stop (DESIGN.md), fixed (the task's horizon),
    # or first_success (the paper-literal cut; it READS THE ENV'S SUCCESS, so it leaks: measurement only)
    horizon: str = "robot_stop"
    # the log-probs the discrete confidence averages: at the sampling temperature ("sampling") or at T = 1
    confidence_temperature: str = "sampling"
    # the chunks the confidence averages: 0 = every chunk of the effective horizon (Eqs. 3 and 5); k > 0 = only
    # its first k chunks, so that when a rollout stops (or idles after finishing) does not enter its score
    confidence_chunks: int = 0
    # the parameters that score confidence: the policy being trained (the paper's) or the frozen SFT policy
    # (its ranking does not drift toward whatever the run has imitated; pool entries stay comparable)
    confidence_policy: str = "current"
    record_rollouts: bool = False  # write <run_dir>/rollouts/epoch_NNNN.npz, one row per rollout
    idle_chunks: int = 2  # robot-stops rule: this many consecutive chunks of little motion end a rollout
    idle_threshold: float = 0.004  # metres of end-effector motion per chunk counted as "stopped"
    checkpoint_every: int = 10  # epochs between checkpoints
    keep_checkpoints: int = 3  # checkpoints kept (older ones are deleted)
    base: str | None = None  # SFT checkpoint to start from; default: <run_dir>/sft


@dataclasses.dataclass
class Config:
    stage: str = "pipeline"  # demos, sft, eval, ttrl or pipeline (demos -> sft -> ttrl)
    seed: int = 0  # every random stream of the run derives from it
    run_dir: str = "runs/default"  # everything the run writes goes here
    # ttrl/pipeline: continue the run in run_dir from its last checkpoint (refused if the config differs in
    # a field that changes the computation, see rundir.fingerprint; ttrl.epochs may grow)
    resume: bool = False
    # ttrl/pipeline: remove the run already in run_dir (checkpoints, metrics, evaluations, configs) first;
    # without it (or resume) a run_dir holding checkpoints is refused
    overwrite: bool = False
    progress: bool = True  # progress bars (off: one line per epoch)
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    demos: DemosConfig = dataclasses.field(default_factory=DemosConfig)
    sft: SFTConfig = dataclasses.field(default_factory=SFTConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    ttrl: TTRLConfig = dataclasses.field(default_factory=TTRLConfig)

    # ---------------------------------------------------------------------------------------------
    @property
    def demos_path(self) -> str:
        return self.demos.path or os.path.join(self.run_dir, "demos.npz")

    @property
    def sft_dir(self) -> str:
        return self.sft.checkpoint or os.path.join(self.run_dir, "sft")

    @property
    def base_dir(self) -> str:
        return self.ttrl.base or self.sft_dir

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class ConfigError(ValueError):
    """A bad config value; the message names the field and what is allowed."""


def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _merge(obj, data: dict, prefix: str = ""):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a mapping, got {data!r}")
    fields = _fields(type(obj))
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in fields:
            raise ConfigError(f"unknown config field {name!r}; valid fields here are {sorted(fields)}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            _merge(current, value, f"{name}.")
        else:
            setattr(obj, key, _coerce_number(value))
    return obj


def _coerce_number(value):
    """YAML 1.1 reads ``1e-5`` (no dot) as a string; take it as the number it means."""
    if isinstance(value, str):
        try:
            return float(value) if any(c in value.lower() for c in ".e") else int(value)
        except ValueError:
            return value
    return value


def parse_override(item: str) -> dict:
    """``a.b=value`` -> {"a": {"b": value}}, the value parsed as YAML (numbers, bools, lists, null)."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} must look like key.sub=value")
    key, raw = item.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw != "" else ""
    except yaml.YAMLError as e:
        raise ConfigError(f"override {item!r}: the value {raw!r} is not valid YAML "
                          f"({getattr(e, 'problem', None) or type(e).__name__}); quote it or close its brackets") from None
    out: dict = {}
    node = out
    parts = key.strip().split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def load_config(path: str | None = None, overrides: list[str] | tuple = ()) -> Config:
    """Defaults, then the YAML file, then the overrides; validated."""
    cfg = Config()
    if path is not None:
        for data in _file_chain(path):
            _merge(cfg, data)
    for item in overrides:
        _merge(cfg, parse_override(item))
    validate(cfg)
    return cfg


def _file_chain(path: str, depth: int = 0) -> list[dict]:
    """The file's mapping, preceded by those it ``inherit``s (a path relative to the file)."""
    if not os.path.exists(path):
        raise ConfigError(f"config file {path!r} does not exist")
    if depth > 8:
        raise ConfigError(f"config {path!r}: 'inherit' chain is too deep (a cycle?)")
    with open(path) as f:
        try:
            data = yaml.safe_load(f) or {}
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
            raise ConfigError(f"config file {path!r} is not valid YAML{where}: "
                              f"{getattr(e, 'problem', None) or type(e).__name__}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path!r} must hold a mapping")
    parent = data.pop("inherit", None)
    if parent is None:
        return [data]
    return _file_chain(os.path.join(os.path.dirname(path), parent), depth + 1) + [data]


# -------------------------------------------------------------------------------------------------
def _check_type(name, value, types, desc):
    if isinstance(value, bool) and bool not in types:
        raise ConfigError(f"{name} must be {desc}, got {value!r}")
    if not isinstance(value, types):
        raise ConfigError(f"{name} must be {desc}, got {value!r}")


def _choice(name, value, allowed):
    if value not in allowed:
        raise ConfigError(f"{name} must be one of {list(allowed)}, got {value!r}")


def _int(name, value, lo=None, hi=None):
    _check_type(name, value, (int,), "an integer")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name} must be an integer {rng}, got {value!r}")


def _float(name, value, lo=None, hi=None, open_lo=False):
    _check_type(name, value, (int, float), "a number")
    if not math.isfinite(value):  # nan passes every comparison below, inf every lower bound
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    bad = (lo is not None and (value <= lo if open_lo else value < lo)) or (hi is not None and value > hi)
    if bad:
        sym = ">" if open_lo else ">="
        rng = f"{sym} {lo}" if hi is None else f"in {'(' if open_lo else '['}{lo}, {hi}]"
        raise ConfigError(f"{name} must be a number {rng}, got {value!r}")


def _bool(name, value):
    _check_type(name, value, (bool,), "true or false")


def validate(cfg: Config) -> Config:
    """Raise ConfigError naming the first bad field and its allowed values."""
    from envs.tasks import SUITES, is_suite_file, load_suite
    from t2vla_jax.reward import FUSION_STRATEGIES, REWARD_MODES
    from t2vla_jax.reward import KL_REDUCTIONS
    from t2vla_jax.policies.backbone import MAX_KEYPOINTS
    from t2vla_jax.demos import OBJECT_FRAMES
    from t2vla_jax.policies.discrete import DECODE_RULES
    from t2vla_jax.policies.flow import FLOW_CONFIDENCES, FLOW_EXPERTS
    from t2vla_jax.ttrl import HORIZONS, SIMILARITY_SPACES
    from t2vla_jax.scoring import NORMALIZATIONS, POOL_INSERTS, SIMILARITIES
    from t2vla_jax.consensus import CONSENSUS_REFERENCES, CONSENSUS_SCORES
    from t2vla_jax.grpo import LOSS_AGGS

    _choice("stage", cfg.stage, STAGES)
    _int("seed", cfg.seed, 0)
    _check_type("run_dir", cfg.run_dir, (str,), "a path")
    _bool("resume", cfg.resume)
    _bool("overwrite", cfg.overwrite)
    if cfg.resume and cfg.overwrite:
        raise ConfigError("resume=true continues the run in run_dir and overwrite=true replaces it; pass one of them")
    _bool("progress", cfg.progress)

    e = cfg.env
    if is_suite_file(e.suite):  # a suite kept outside envs/suites: it must load (errors name its file)
        try:
            load_suite(e.suite)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ConfigError(f"env.suite: {err}") from None
    else:
        _choice("env.suite", e.suite, SUITES)
    if e.tasks is not None:
        names = list(load_suite(e.suite).task_names)
        if not isinstance(e.tasks, list) or not e.tasks:
            raise ConfigError(f"env.tasks must be null or a non-empty list of task names from {names}")
        for t in e.tasks:
            _choice("env.tasks[]", t, names)
    _choice("env.states", e.states, STATE_SETS)
    _int("env.image_size", e.image_size, 8, 256)
    _bool("env.wrist_camera", e.wrist_camera)
    if e.max_steps is not None:
        _int("env.max_steps", e.max_steps, 1)

    p = cfg.policy
    _choice("policy.kind", p.kind, POLICY_KINDS)
    _choice("policy.size", p.size, POLICY_SIZES)
    _int("policy.horizon", p.horizon, 1, 64)
    _int("policy.n_bins", p.n_bins, 2, 4096)
    if p.decode is not None:
        _choice("policy.decode", p.decode, DECODE_RULES)
    _float("policy.decode_sigma", p.decode_sigma, 0, open_lo=True)
    _int("policy.denoise_steps", p.denoise_steps, *DENOISE_STEPS_RANGE)
    _float("policy.noise_level", p.noise_level, 0, open_lo=True)
    _choice("policy.flow_expert", p.flow_expert, FLOW_EXPERTS)
    _choice("policy.flow_confidence", p.flow_confidence, FLOW_CONFIDENCES)
    _int("policy.flow_confidence_draws", p.flow_confidence_draws, 1, 64)
    _float("policy.flow_confidence_bandwidth", p.flow_confidence_bandwidth, 0, open_lo=True)
    _int("policy.keypoints", p.keypoints, 0, MAX_KEYPOINTS)
    _float("policy.object_aux", p.object_aux, 0)
    _choice("policy.object_frame", p.object_frame, OBJECT_FRAMES)
    if p.execute is not None:
        _int("policy.execute", p.execute, 1, p.horizon)

    d = cfg.demos
    _int("demos.per_task", d.per_task, 1, 1000)
    _int("demos.hold_steps", d.hold_steps, 0)
    _bool("demos.keep_failed", d.keep_failed)
    _float("demos.speed_min", d.speed_min, 0, 1, open_lo=True)
    _float("demos.speed_max", d.speed_max, d.speed_min, 1)

    s = cfg.sft
    _int("sft.steps", s.steps, 0)
    _int("sft.batch_size", s.batch_size, 1)
    _float("sft.lr", s.lr, 0, open_lo=True)
    _float("sft.weight_decay", s.weight_decay, 0)
    _int("sft.warmup", s.warmup, 0)
    _float("sft.ema_decay", s.ema_decay, 0, 0.9999)
    _int("sft.augment_px", s.augment_px, 0, 16)
    _int("sft.log_every", s.log_every, 1)

    v = cfg.eval
    _int("eval.inits", v.inits, 1, 50)
    _int("eval.every", v.every, 0)
    _int("eval.videos", v.videos, 0)
    _int("eval.video_size", v.video_size, 8, 512)
    _bool("eval.sampled", v.sampled)

    r = cfg.reward
    _choice("reward.mode", r.mode, REWARD_MODES)
    _choice("reward.fusion", r.fusion, FUSION_STRATEGIES)
    _choice("reward.similarity", r.similarity, SIMILARITIES)
    _choice("reward.normalization", r.normalization, NORMALIZATIONS)
    _choice("reward.kl_reduce", r.kl_reduce, KL_REDUCTIONS)
    _bool("reward.per_batch_advantage", r.per_batch_advantage)
    _float("reward.random_p", r.random_p, 0, 1)
    _choice("reward.consensus", r.consensus, CONSENSUS_SCORES)
    _choice("reward.consensus_reference", r.consensus_reference, CONSENSUS_REFERENCES)
    if r.consensus_reference != "group" and r.mode != "consensus":
        raise ConfigError(f"reward.consensus_reference applies to reward.mode: consensus only, got mode {r.mode!r}; "
                          f"leave it 'group'")
    if r.consensus_voter_temperature is not None:
        _float("reward.consensus_voter_temperature", r.consensus_voter_temperature, 0, open_lo=True)
        if r.consensus_reference != "base":
            raise ConfigError("reward.consensus_voter_temperature applies to reward.consensus_reference: base only, "
                              f"got {r.consensus_reference!r}; leave it null")
        if p.kind != "discrete":
            raise ConfigError("reward.consensus_voter_temperature applies to discrete policies (a flow policy samples "
                              "at policy.noise_level); with policy.kind: flow leave it null")
    _choice("reward.space", r.space, tuple(SIMILARITY_SPACES))
    _choice("reward.pool_insert", r.pool_insert, POOL_INSERTS)
    _bool("reward.length_neutral", r.length_neutral)
    if r.length_neutral and r.mode in ("env_success", "random"):
        raise ConfigError(f"reward.length_neutral applies to the self-reward modes; under reward.mode: {r.mode} the "
                          f"length is the oracle's first-success cut or unrelated to the reward; leave it false")

    t = cfg.ttrl
    _int("ttrl.epochs", t.epochs, 0)
    _int("ttrl.groups", t.groups, 1)
    _int("ttrl.group_size", t.group_size, 2)  # GRPO needs at least two rollouts per group
    if r.mode == "consensus" and t.group_size < 3:
        raise ConfigError(f"reward.mode: consensus needs ttrl.group_size >= 3 (in a pair each rollout's agreement "
                          f"with the other is the same number, so every advantage is 0), got {t.group_size}")
    _float("ttrl.temperature", t.temperature, 0, open_lo=True)
    _choice("ttrl.init_source", t.init_source, INIT_SOURCES)
    _float("ttrl.lr", t.lr, 0)
    _choice("ttrl.schedule", t.schedule, SCHEDULES)
    _int("ttrl.warmup_epochs", t.warmup_epochs, 0, t.epochs)
    _float("ttrl.weight_decay", t.weight_decay, 0)
    _float("ttrl.clip_low", t.clip_low, 0, 1)
    _float("ttrl.clip_high", t.clip_high, 0)
    _float("ttrl.entropy_coef", t.entropy_coef, 0)
    _float("ttrl.grad_clip", t.grad_clip, 0, open_lo=True)
    _float("ttrl.early_stop_kl", t.early_stop_kl, 0)
    _int("ttrl.update_epochs", t.update_epochs, 1)
    _int("ttrl.minibatches", t.minibatches, 1)
    _choice("ttrl.loss_agg", t.loss_agg, LOSS_AGGS)
    _choice("ttrl.token_mask", t.token_mask, TOKEN_MASKS)
    _bool("ttrl.gripper_sign", t.gripper_sign)
    _choice("ttrl.horizon", t.horizon, HORIZONS)
    if r.consensus_reference == "base" and t.horizon == "first_success":
        raise ConfigError("reward.consensus_reference: base records no success for its reference rollouts, so it "
                          "cannot cut them at the first success; set ttrl.horizon to one of ['robot_stop', 'fixed']")
    _choice("ttrl.confidence_temperature", t.confidence_temperature, CONFIDENCE_TEMPERATURES)
    _choice("ttrl.confidence_policy", t.confidence_policy, CONFIDENCE_POLICIES)
    _int("ttrl.confidence_chunks", t.confidence_chunks, 0)
    if p.kind == "flow" and p.flow_confidence == "sde" and t.confidence_policy != "current":
        raise ConfigError("ttrl.confidence_policy: reference needs a flow confidence that re-scores the chunk "
                          "(policy.flow_confidence: mode or draws); Eq. 4 ('sde') is the sampling chain's own "
                          f"likelihood, got {t.confidence_policy!r}")
    _bool("ttrl.record_rollouts", t.record_rollouts)
    if p.kind == "flow" and t.confidence_temperature != "sampling":
        raise ConfigError("ttrl.confidence_temperature applies to discrete policies (the flow policy samples with "
                          f"policy.noise_level); with policy.kind: flow leave it 'sampling', got {t.confidence_temperature!r}")
    if p.kind == "discrete" and p.flow_confidence != "sde":
        raise ConfigError(f"policy.flow_confidence applies to flow policies; with policy.kind: discrete leave it "
                          f"'sde', got {p.flow_confidence!r}")
    if r.space == "ee" and r.normalization == "fixed":
        raise ConfigError("reward.space: ee needs reward.normalization: per_task (the fixed bounds [-1, 1] are the "
                          "actions'; the end-effector path is in metres)")
    if r.mode == "env_success" and t.horizon != "robot_stop":
        raise ConfigError(f"ttrl.horizon has no effect under reward.mode: env_success (the oracle cuts every rollout "
                          f"at its first success); leave it 'robot_stop', got {t.horizon!r}")
    n = t.groups * t.group_size
    if n % t.minibatches:
        raise ConfigError(f"ttrl.minibatches must divide ttrl.groups * ttrl.group_size = {n}, got {t.minibatches}")
    _float("ttrl.kl_coef", t.kl_coef, 0)
    _float("ttrl.kl_loss_coef", t.kl_loss_coef, 0)
    _float("ttrl.kl_target", t.kl_target, 0, open_lo=True)
    _float("ttrl.kl_horizon", t.kl_horizon, 0, open_lo=True)
    _bool("ttrl.adaptive_kl", t.adaptive_kl)
    _int("ttrl.pool_size", t.pool_size, 1)
    _int("ttrl.idle_chunks", t.idle_chunks, 1)
    _float("ttrl.idle_threshold", t.idle_threshold, 0)
    _int("ttrl.checkpoint_every", t.checkpoint_every, 1)
    _int("ttrl.keep_checkpoints", t.keep_checkpoints, 1)
    return cfg


def field_notes() -> dict[str, str]:
    """``{"section.field": note}``: each field's comment in this module's dataclasses (the comment at the end
    of its line, else the comment lines just above it), one line, for ``--help``."""
    import inspect
    import re

    notes = {}
    for section, cls in (("", Config), *((f.name + ".", f.default_factory) for f in dataclasses.fields(Config)
                                          if f.default_factory is not dataclasses.MISSING)):
        above = []
        for line in inspect.getsource(cls).splitlines()[1:]:
            text = line.strip()
            if text.startswith("#"):
                above.append(text.lstrip("# ").strip())
                continue
            m = re.match(r"(\w+):[^#]*?(?:#\s*(.*))?$", text)
            if m and not text.startswith(("def ", "@", "return")):
                note = m.group(2) or " ".join(above)
                if note:
                    notes[section + m.group(1)] = note if len(note) <= 110 else note[:107].rstrip() + "..."
            above = []
    return notes


def describe(path: str | None = None) -> str:
    """Every field with the value a run without overrides uses (the config file at ``path`` over the
    built-in defaults; the built-in one beside it where the file changes it) and its note, for ``--help``."""
    from t2vla_jax.grpo import LOSS_AGGS
    from t2vla_jax.policies.flow import FLOW_CONFIDENCES
    from t2vla_jax.scoring import POOL_INSERTS
    from t2vla_jax.ttrl import HORIZONS, SIMILARITY_SPACES

    lines = []
    notes = field_notes()
    run = load_config(path, []) if path else Config()

    def walk(obj, built_in, prefix):
        for f in dataclasses.fields(obj):
            value, default = getattr(obj, f.name), getattr(built_in, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, default, f"{prefix}{f.name}.")
                continue
            key = prefix + f.name
            line = f"  {key} = {value!r}" + (f"  [built-in: {default!r}]" if value != default else "")
            lines.append(line + (f"  -- {notes[key]}" if key in notes else ""))

    walk(run, Config(), "")
    allowed = {
        "stage": STAGES, "policy.kind": POLICY_KINDS, "policy.size": POLICY_SIZES,
        "ttrl.init_source": INIT_SOURCES, "ttrl.schedule": SCHEDULES, "ttrl.loss_agg": LOSS_AGGS,
        "env.states": STATE_SETS, "ttrl.token_mask": TOKEN_MASKS,
        "ttrl.confidence_temperature": CONFIDENCE_TEMPERATURES, "ttrl.horizon": HORIZONS,
        "ttrl.confidence_policy": CONFIDENCE_POLICIES,
        "reward.space": tuple(SIMILARITY_SPACES), "reward.pool_insert": POOL_INSERTS,
        "policy.flow_confidence": FLOW_CONFIDENCES,
    }
    lines.append("\nallowed values: " + "; ".join(f"{k}: {', '.join(v)}" for k, v in allowed.items()))
    lines.append("reward.mode, reward.fusion, reward.similarity, env.suite: see README (validated on load)")
    return "\n".join(lines)


def dump(cfg: Config, path: str) -> None:
    with open(path, "w") as f:
        yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
