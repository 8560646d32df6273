"""Builders for the PPO-UE recipe: environments, collector, actor, critic, loss, optimiser.

Kept apart from ``ppo_ue.py`` so that the recipe reads top to bottom as the
algorithm; each function here builds one thing from its slice of the config.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from functools import cache, partial

import gymnasium as gym
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import A2CLoss, ClipPPOLoss, KLPENPPOLoss, ReinforceLoss

from recipes.builders.compiled_policy import (
    CompiledOnInputs,
    finish_deferred_compiles,
    start_deferred_compiles,
)
from recipes.builders.normalization import RunningObsNorm
from recipes.builders.settle import SettleOnce
from recipes.builders.vector_env import DropInfo, SyncGymEnv
from torchrl_ue import AnnealedNormalScale

LOSSES = ("clip_ppo", "klpen_ppo", "a2c", "reinforce")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


def resolve_device(name: str) -> torch.device:
    """The ``device`` key: ``auto`` is CUDA when present, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# --------------------------------------------------------------------------- environments
def make_env(
    name: str,
    num_envs: int,
    max_episode_steps: int,
    *,
    seed: int | None = None,
    render_mode: str | None = None,
    render_size: int | None = None,
) -> SyncGymEnv:
    """``num_envs`` copies of a gymnasium env in one in-process vector env.

    Gymnasium's default NEXT_STEP autoreset corrupts TorchRL data (all-zero
    next observations and a fake transition per episode), so autoreset is
    DISABLED and TorchRL resets finished sub-envs itself. :class:`SyncGymEnv`
    gives what ``TransformedEnv(GymWrapper(venv), Compose(DoubleToFloat(),
    StepCounter(), RewardSum()))`` gives (float32 data, ``step_count``,
    ``episode_reward``) with one TensorDict per step.

    Args:
        name: gymnasium id, e.g. ``"Walker2d-v5"``.
        num_envs: number of sub-environments.
        max_episode_steps: horizon; episodes are truncated there.
        seed: seeds sub-env ``i`` with ``seed + i``.
        render_mode: gymnasium's ``render_mode`` (``"rgb_array"`` for :meth:`SyncGymEnv.render`).
        render_size: width and height of rendered frames (MuJoCo envs).

    Observation normalisation, when configured, lives in the models
    (:class:`normalization.RunningObsNorm`), not in the env.
    """
    options = {"render_mode": render_mode} if render_mode is not None else {}
    if render_mode == "rgb_array":
        options.update(tracking_camera(name))
    if render_size is not None:
        options.update(width=int(render_size), height=int(render_size))
    venv = SyncVectorEnv(
        [
            lambda: DropInfo(
                gym.make(
                    name, max_episode_steps=max_episode_steps, disable_env_checker=True, **options
                )
            )
            for _ in range(num_envs)
        ],
        autoreset_mode=AutoresetMode.DISABLED,
        copy=False,  # SyncGymEnv copies the observations itself (as float32)
    )
    env = SyncGymEnv(venv)
    if seed is not None:
        env.set_seed(seed)
    return env


TRACKING_CAMERA = "track"  # the MuJoCo v5 models' camera that follows the agent's torso


@cache
def tracking_camera(name: str) -> dict[str, str]:
    """``{"camera_name": "track"}`` where the env's MuJoCo model has a tracking camera, else
    ``{}``. Gymnasium renders ``rgb_array`` frames from a free camera (``camera_id=-1``), from
    which a walking agent soon walks out of view; the model's own ``track`` camera follows it
    (Walker2d, Hopper, HalfCheetah, Ant and Humanoid v5 have one)."""
    import mujoco  # gymnasium's MuJoCo envs import it anyway; other envs never need it

    env = gym.make(name, disable_env_checker=True)
    try:
        model = getattr(env.unwrapped, "model", None)
        if not isinstance(model, mujoco.MjModel):
            return {}
        found = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, TRACKING_CAMERA) >= 0
        return {"camera_name": TRACKING_CAMERA} if found else {}
    finally:
        env.close()


def compiles_policy(compile_policy) -> bool:
    """Whether ``compile_policy`` (``torch.compile``'s keyword arguments, ``True``, or ``False`` /
    ``None``) asks for a compiled policy, as TorchRL's ``Collector(compile_policy=...)`` reads it."""
    return compile_policy not in (False, None)


def settle_hook(compile_policy, workers: int, narrow_guards: bool = True) -> SettleOnce:
    """The collector's ``post_collect_hook``: each process that collects settles after its first
    batch, its start-up heap frozen and, with ``narrow_guards``, in a worker process whose one
    compiled thing is the policy, only the guards that choose between the policy's traces
    checked (with one worker the collector runs in the trainer's process, which settles
    itself)."""
    compiled = compiles_policy(compile_policy)
    return SettleOnce(narrow_guards=narrow_guards and compiled and workers > 1)


class SettleAfterCompile:
    """A collector worker's ``pre_collect_hook`` where its policy compiles between batches
    (``CompiledOnInputs(deferred=True)``): before the second batch, waits for the compile the
    first batch's ``post_collect_hook`` began (:func:`start_deferred_compiles`), then settles
    (``settle``, a :class:`SettleOnce`): the heap frozen with the compiled code in it, the
    guards narrowed once the policy has met its one input."""

    def __init__(self, settle: SettleOnce) -> None:
        self.settle = settle

    def __call__(self) -> None:
        if finish_deferred_compiles():
            self.settle(None)


def defers_compile(compile_policy, workers: int) -> bool:
    """Whether the collector's compiled policy collects its first batch eagerly and compiles
    while the trainer runs its first update (``CompiledOnInputs``' ``deferred``): in workers,
    which wait idle through that update; with one worker the collector runs in the trainer's
    process, where the compile would take the update's own time."""
    return compiles_policy(compile_policy) and workers > 1


def collector_hooks(compile_policy, workers: int, narrow_guards: bool = True):
    """The collector's hooks: the ``post_collect_hook`` that settles each process after its
    first batch (:func:`settle_hook`), or where the policy compiles between batches
    (:func:`defers_compile`), a ``post_collect_hook`` that starts the compile and a
    ``pre_collect_hook`` that waits for it and then settles (:class:`SettleAfterCompile`)."""
    settle = settle_hook(compile_policy, workers, narrow_guards)
    if defers_compile(compile_policy, workers):
        return {
            "post_collect_hook": start_deferred_compiles,
            "pre_collect_hook": SettleAfterCompile(settle),
        }
    return {"post_collect_hook": settle}


def trainer_settle(compile_policy, workers: int, narrow_guards: bool = True) -> SettleOnce:
    """The trainer's own settling, after its second iteration: with ``narrow_guards``, only the
    guards between its traces checked, unless the collector runs a compiled policy in the
    trainer's process (one worker). That policy re-traces whenever tensordict's tensorclass
    memo grows, which the trainer's updates and evaluations do (``TORCH_LOGS=recompiles``:
    ``len(...tensordict.utils._TENSORCLASS_MEMO) != 54``), so it is never warmed up on all its
    inputs; under the narrowed stance such a re-trace is refused (a ``standard_sweep`` Walker2d
    run of 16,384 frames evaluating every 4,096 changed its values from its sixth iteration on)."""
    in_process_policy = compiles_policy(compile_policy) and workers == 1
    return SettleOnce(narrow_guards=narrow_guards and not in_process_policy)


def make_collector(
    env_cfg,
    collector_cfg,
    policy,
    *,
    total_frames: int,
    postproc,
    seed: int,
    compile_policy=False,
    narrow_guards: bool = True,
):
    """A ``Collector`` over one vector env, or a ``MultiSyncCollector`` over
    ``collector.workers`` processes, each with its own ``env.num_envs`` vector env.

    Collection runs on the CPU whatever device the policy lives on; after each
    update ``collector.update_policy_weights_()`` carries the weights, the gate's
    threshold and snapshot, the annealed std and the normalisation statistics to
    the collector's copy of the policy (a no-op where that copy is the policy
    itself: one process, one device). With ``narrow_guards`` and a compiled policy, each
    worker checks only the guards between the policy's traces after its first batch
    (:func:`settle_hook`).

    A compiled policy in workers collects its first batch eagerly and compiles while the
    trainer runs its first update (:func:`defers_compile`).
    """
    make = partial(make_env, env_cfg.name, env_cfg.num_envs, env_cfg.max_episode_steps)
    workers = int(collector_cfg.workers)
    if compiles_policy(compile_policy):  # compiled on what it reads: one trace a process
        options = compile_policy if isinstance(compile_policy, dict) else {}
        deferred = defers_compile(compile_policy, workers)
        policy = CompiledOnInputs(policy, deferred=deferred, **options)
    batch = int(collector_cfg.frames_per_batch)
    kwargs = {
        "frames_per_batch": batch,
        # whole batches: what TorchRL collects anyway (it rounds up, with a warning); the
        # recipe's loop stops at the first batch that reaches the configured total
        "total_frames": batch * math.ceil(total_frames / batch),
        "postproc": postproc,
        "env_device": "cpu",
        "policy_device": "cpu",
        "storing_device": "cpu",
        "auto_register_policy_transforms": False,
    }
    kwargs.update(collector_hooks(compile_policy, workers, narrow_guards))
    if workers == 1:
        # seeded at construction too: the Collector resets its env before set_seed runs
        collector = Collector(partial(make, seed=seed), policy, **kwargs)
    else:
        collector = MultiSyncCollector([make] * workers, policy, num_sub_threads=1, **kwargs)
    collector.set_seed(seed)
    return collector


# --------------------------------------------------------------------------- models
def _mlp(in_features: int, out_features: int, hidden, activation: str, head_gain: float) -> MLP:
    net = MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=ACTIVATIONS[activation],
    )
    # CleanRL / sota init: orthogonal hidden layers, a small policy head.
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for layer in linears:
        nn.init.orthogonal_(layer.weight, math.sqrt(2))
        nn.init.zeros_(layer.bias)
    nn.init.orthogonal_(linears[-1].weight, head_gain)
    return net


def make_obs_norm(env) -> RunningObsNorm:
    """One normaliser, to be shared by actor and critic."""
    return RunningObsNorm(env.observation_spec["observation"].shape[-1])


def _with_norm(obs_norm: nn.Module | None, *modules: nn.Module) -> nn.Sequential:
    return nn.Sequential(*([obs_norm] if obs_norm is not None else []), *modules)


def make_actor(
    policy_cfg, env, obs_norm: RunningObsNorm | None = None, device: torch.device | str = "cpu"
) -> ProbabilisticActor:
    """Gaussian actor with the paper's annealed std or a learned state-independent std (its
    distribution's bounds on ``device``; move the actor there)."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    action_spec = env.full_action_spec_unbatched["action"]
    act_dim = action_spec.shape[-1]
    loc_net = _mlp(
        obs_dim, act_dim, policy_cfg.hidden, policy_cfg.activation, float(policy_cfg.head_gain)
    )
    if policy_cfg.std == "scheduled":
        scale = AnnealedNormalScale(
            int(policy_cfg.annealing_frames),
            log_std_init=float(policy_cfg.log_std_init),
            log_std_end=float(policy_cfg.log_std_end),
        )
    else:
        scale = AddStateIndependentNormalScale(act_dim, init_value=float(policy_cfg.log_std_init))
    if policy_cfg.distribution == "tanh_normal":
        dist_class = TanhNormal
        dist_kwargs = {
            "low": action_spec.space.low.to(device),
            "high": action_spec.space.high.to(device),
        }
    else:
        dist_class, dist_kwargs = IndependentNormal, {}
    return ProbabilisticActor(
        TensorDictModule(
            _with_norm(obs_norm, loc_net, scale), in_keys=["observation"], out_keys=["loc", "scale"]
        ),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
        default_interaction_type=ExplorationType.DETERMINISTIC,
    )


def scale_schedule(actor: ProbabilisticActor) -> AnnealedNormalScale | None:
    """The actor's annealed scale module, if it has one (to step it with frames)."""
    return next((m for m in actor.modules() if isinstance(m, AnnealedNormalScale)), None)


def make_critic(critic_cfg, env, obs_norm: RunningObsNorm | None = None) -> ValueOperator:
    obs_dim = env.observation_spec["observation"].shape[-1]
    net = _mlp(obs_dim, 1, critic_cfg.hidden, critic_cfg.activation, head_gain=1.0)
    return ValueOperator(_with_norm(obs_norm, net), in_keys=["observation"])


@contextmanager
def spec_env(env_name: str, max_episode_steps: int):
    """One env of ``env_name``, for the specs a model is built from; closed afterwards."""
    env = make_env(env_name, 1, max_episode_steps)
    try:
        yield env
    finally:
        env.close()


def make_models(cfg, *, critic: bool = True, device: torch.device | str = "cpu"):
    """``(actor, critic, obs_norm)`` of a run from its config (env, policy and critic groups),
    in the trainer's order of construction, on ``device``; one env is made for its specs.
    ``critic`` is ``None`` when not asked for, ``obs_norm`` (shared by both models) when not
    configured."""
    with spec_env(cfg.env.name, cfg.env.max_episode_steps) as env:
        obs_norm = make_obs_norm(env) if cfg.env.normalize_obs else None
        actor = make_actor(cfg.policy, env, obs_norm, device)
        value = make_critic(cfg.critic, env, obs_norm) if critic else None
    actor.to(device)  # obs_norm moves with it
    if value is not None:
        value.to(device)
    return actor, value, obs_norm


def make_actor_for(env_name: str, max_episode_steps: int, policy_cfg) -> ProbabilisticActor:
    """:func:`make_actor` for ``env_name``, without observation normalisation (a ``_target_``
    of ``configs/ppo_ue_trainer.yaml``)."""
    with spec_env(env_name, max_episode_steps) as env:
        return make_actor(policy_cfg, env)


def make_critic_for(env_name: str, max_episode_steps: int, critic_cfg) -> ValueOperator:
    """:func:`make_critic` for ``env_name``, without observation normalisation."""
    with spec_env(env_name, max_episode_steps) as env:
        return make_critic(critic_cfg, env)


def make_loss(loss_cfg, actor, critic):
    """The configured on-policy loss, given the bare actor (never the gate)."""
    name = loss_cfg.name
    # functional=False: the loss calls the modules themselves instead of swapping their
    # parameters in at every call (the same values)
    common = {"actor_network": actor, "critic_network": critic, "functional": False}
    entropy = {
        "entropy_bonus": float(loss_cfg.get("entropy_coeff", 0.0)) > 0,
        "entropy_coeff": float(loss_cfg.get("entropy_coeff", 0.0)),
    }
    ppo = {
        **common,
        **entropy,
        "critic_coeff": float(loss_cfg.get("critic_coeff", 0.0)),
        "loss_critic_type": "l2",
        "normalize_advantage": bool(loss_cfg.get("normalize_advantage", False)),
    }
    if name == "clip_ppo":
        return ClipPPOLoss(**ppo, clip_epsilon=float(loss_cfg.clip_epsilon))
    if name == "klpen_ppo":
        return KLPENPPOLoss(**ppo, dtarg=float(loss_cfg.dtarg), beta=float(loss_cfg.beta))
    if name == "a2c":
        return A2CLoss(
            **common, **entropy, critic_coeff=float(loss_cfg.critic_coeff), loss_critic_type="l2"
        )
    if name == "reinforce":
        return ReinforceLoss(**common, loss_critic_type="l2")
    raise ValueError(f"loss.name must be one of {', '.join(LOSSES)}; got {name!r}.")
