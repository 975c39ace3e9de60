"""``rossgc train``: PPO training of pi_NN (paper §IV-C, Table 4) and its export / scaling into
the certified class (§IV-D).

    # train + export (unscaled); the shipped policies/iris_raw.npz (1.2M steps, ~20 min here):
    nice rossgc train --vehicle vehicles/iris-codesign.toml --timesteps 1200000 --seed 0 \\
        --entropy-weight 0 --normalize-advantage --out policies/iris_raw.npz
    # scale into the class of a certificate (re-run whenever the certificate changes):
    rossgc train --scale-only --policy policies/iris_raw.npz \\
                 --certificate certificates/iris.json --out policies/iris.npz

Network (paper Fig. 4): actor = 5 hidden layers x 64 ReLU, linear last layer (the mean branch);
the variance branch is SB3's state-independent log_std vector (a diagonal Gaussian). Critic =
4 hidden layers x 256 ReLU. Both read the observation through a fixed diagonal normalisation
(OBS_SCALE) that the export folds into the first layer; the action scale (ACTION_SCALE_N)
is folded into the last one, so the exported net maps s [SI] -> u_NN [N].

Table 4 mapping onto SB3:
  * clip 0.2, gamma 0.99, GAE lambda 0.95: as is.
  * experience horizon 2048 and minibatch 2048: the rollout holds 2048 transitions in total
    (n_steps = 2048 / n_envs per env), one minibatch per epoch.
  * entropy loss weight 0.4 (a MATLAB rlPPOAgent option): SB3's ent_coef multiplies
    -mean(entropy) of the whole 4-D Gaussian (a sum over action dimensions). The default maps
    the paper's weight to the per-dimension entropy, ent_coef = 0.4 / 4 = 0.1, with unnormalised
    advantages (MATLAB's default). Measured here (300k steps, seed 0): that setting lets the
    exploration std grow (0.37 -> 0.94 in action units) and the deterministic policy ends below
    PD alone (mean return 352 vs 430 on 64 resets), whereas ``--entropy-weight 0
    --normalize-advantage`` reaches 457 with std ~0.35; the shipped policy uses the latter.
  * actor lr 1e-3, critic lr 1e-2: one Adam with two parameter groups (actor: policy MLP,
    mean head, log_std; critic: value MLP and head); SB3's learning-rate update is overridden
    to keep the 1:10 ratio.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from rossgc_mav.core.paths import CERTIFICATES, DEFAULT_VEHICLE, POLICIES, RUNS

__all__ = ["add_arguments", "run", "OBS_SCALE", "export_weights", "scale_policy", "train"]

# Typical magnitude of each state group inside the certified box (m, rad, m/s, rad/s): the
# fixed observation normalisation x_n = s / OBS_SCALE, folded into the first layer at export.
OBS_SCALE = np.repeat([2.0, 0.25, 2.0, 0.25], 3)
ACTOR_HIDDEN = (64,) * 5
CRITIC_HIDDEN = (256,) * 4
LOG_STD_INIT = -1.0  # initial exploration std = 0.37 in action units (0.74 N per rotor)
N_ACTIONS = 4


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle TOML (default %(default)s)")
    p.add_argument("--out", default=None,
                   help="policy .npz to write (default policies/<vehicle>_raw.npz; with --scale-only required)")
    p.add_argument("--timesteps", type=int, default=1_000_000, help="PPO environment steps (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=16, help="batched envs (rollout = 2048 steps in total)")
    p.add_argument("--run-dir", default=None, help="checkpoints + progress.csv (default runs/train-<out stem>)")
    p.add_argument("--checkpoint-every", type=int, default=100_000, help="steps between checkpoints")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--episode-steps", type=int, default=None, help="TimeLimit steps (default sim.env.EPISODE_STEPS)")
    g = p.add_argument_group("PPO (paper Table 4 defaults)")
    g.add_argument("--clip", type=float, default=0.2)
    g.add_argument("--gamma", type=float, default=0.99)
    g.add_argument("--gae-lambda", type=float, default=0.95)
    g.add_argument("--entropy-weight", type=float, default=0.4,
                   help="paper entropy loss weight; SB3 ent_coef = weight / 4 (per action dimension)")
    g.add_argument("--actor-lr", type=float, default=1e-3)
    g.add_argument("--critic-lr", type=float, default=1e-2)
    g.add_argument("--horizon", type=int, default=2048, help="experience horizon (transitions per update)")
    g.add_argument("--batch-size", type=int, default=2048)
    g.add_argument("--n-epochs", type=int, default=10)
    g.add_argument("--normalize-advantage", action="store_true", help="SB3 advantage normalisation (off: MATLAB)")
    p.add_argument("--lipschitz-aware", type=float, default=None, metavar="L",
                   help="beyond the paper: after every gradient step rescale the actor's layers so that the "
                        "product of spectral norms of the exported net stays <= L (so LipSDP <= L too)")
    p.add_argument("--export-only", metavar="SB3_ZIP", default=None,
                   help="no training: export a saved SB3 model / checkpoint (.zip) to --out")
    s = p.add_argument_group("scaling into the certified class")
    s.add_argument("--scale-only", action="store_true", help="no training: scale --policy to meet --certificate")
    s.add_argument("--policy", default=None, help="raw policy .npz to scale")
    s.add_argument("--certificate", default=None, help="certificate JSON (default: the only one in certificates/)")
    s.add_argument("--margin", type=float, default=0.98, help="scale s = margin * L*/L_LipSDP (default %(default)s)")
    s.add_argument("--scale-up", action="store_true",
                   help="also scale a policy whose bound is below margin * L* up to it (a Lipschitz-aware policy: "
                        "use the certified room); default: such a policy is kept as trained")


# --- export -------------------------------------------------------------------------------

def lipschitz_bounds(weights, state_scale: np.ndarray | None = None) -> tuple[float, float]:
    """(LipSDP-Neuron l2 bound, inf-norm product) of a ReLU net (certify.lipschitz), in the state norm
    ||s / state_scale||_2 (state_scale (12,) [SI units per unit]; None: the SI 2-norm)."""
    from certify.lipschitz import inf_norm_product, lipsdp_neuron
    from rossgc_mav.artifacts.policy import weights_in_norm

    W = weights_in_norm(weights, state_scale)
    return float(lipsdp_neuron(W)), float(inf_norm_product(W))


def export_weights(sb3_policy, action_scale_N: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Mean branch of an SB3 actor as plain (W (out, in), b) layers mapping s [SI] -> u_NN [N]:
    OBS_SCALE folded into the first layer, action_scale_N into the last, pi(0) = 0 exactly."""
    import torch.nn as nn

    from rossgc_mav.artifacts.policy import zero_output_at_origin

    linears = [m for m in sb3_policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    linears.append(sb3_policy.action_net)
    W = [m.weight.detach().cpu().double().numpy().copy() for m in linears]
    b = [m.bias.detach().cpu().double().numpy().copy() for m in linears]
    W[0] = W[0] / OBS_SCALE[None, :]
    W[-1], b[-1] = action_scale_N * W[-1], action_scale_N * b[-1]
    return W, zero_output_at_origin(W, b)


def _actor_linears(sb3_policy):
    import torch.nn as nn

    return [m for m in sb3_policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)] + [sb3_policy.action_net]


def spectral_projection_hook(sb3_policy, L_target: float, action_scale_N: float):
    """Optimizer post-step hook: if the product of the exported layers' spectral norms exceeds
    L_target, shrink every actor layer's weights by the same factor (L_target / product)^(1/k)."""
    import torch

    linears = _actor_linears(sb3_policy)
    fold = [None] * len(linears)
    fold[0] = torch.as_tensor(1.0 / OBS_SCALE, dtype=torch.float32)

    def hook(optimizer, args, kwargs):
        with torch.no_grad():
            norms = []
            for i, m in enumerate(linears):
                Wf = m.weight * fold[i][None, :] if fold[i] is not None else m.weight
                norms.append(torch.linalg.matrix_norm(Wf, ord=2))
            prod = float(torch.stack(norms).prod()) * action_scale_N
            if prod > L_target:
                shrink = (L_target / prod) ** (1.0 / len(linears))
                for m in linears:
                    m.weight.mul_(shrink)

    return hook


# --- training -----------------------------------------------------------------------------

def _policy_class():
    """SB3 actor-critic with a fixed observation normalisation and two learning rates."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class FixedScale(BaseFeaturesExtractor):
        def __init__(self, observation_space: gym.spaces.Box):
            super().__init__(observation_space, features_dim=int(observation_space.shape[0]))
            self.register_buffer("inv_scale", torch.as_tensor(1.0 / OBS_SCALE, dtype=torch.float32))

        def forward(self, obs):
            return obs * self.inv_scale

    class TwoRatePolicy(ActorCriticPolicy):
        critic_lr_ratio = 10.0  # set before construction by make_model

        def __init__(self, *args, **kwargs):
            kwargs.setdefault("features_extractor_class", FixedScale)
            super().__init__(*args, **kwargs)

        def _build(self, lr_schedule) -> None:
            super()._build(lr_schedule)
            critic = list(self.mlp_extractor.value_net.parameters()) + list(self.value_net.parameters())
            ids = {id(q) for q in critic}
            actor = [q for q in self.parameters() if id(q) not in ids]
            lr = lr_schedule(1)
            self.optimizer = self.optimizer_class(
                [{"params": actor, "lr": lr, "lr_ratio": 1.0},
                 {"params": critic, "lr": lr * self.critic_lr_ratio, "lr_ratio": self.critic_lr_ratio}],
                lr=lr, **self.optimizer_kwargs)

    return TwoRatePolicy


def _ppo_class():
    from stable_baselines3 import PPO

    class TwoRatePPO(PPO):
        def _update_learning_rate(self, optimizers) -> None:
            lr = self.lr_schedule(self._current_progress_remaining)
            self.logger.record("train/learning_rate", lr)
            for group in self.policy.optimizer.param_groups:
                group["lr"] = lr * group["lr_ratio"]

    return TwoRatePPO


def make_model(env, args, seed: int):
    import torch.nn as nn

    policy_cls = _policy_class()
    policy_cls.critic_lr_ratio = args.critic_lr / args.actor_lr
    if args.horizon % env.num_envs:
        raise SystemExit(f"--horizon {args.horizon} must be a multiple of --n-envs {env.num_envs}")
    return _ppo_class()(
        policy_cls, env, learning_rate=args.actor_lr, n_steps=args.horizon // env.num_envs,
        batch_size=args.batch_size, n_epochs=args.n_epochs, gamma=args.gamma, gae_lambda=args.gae_lambda,
        clip_range=args.clip, ent_coef=args.entropy_weight / N_ACTIONS,
        normalize_advantage=args.normalize_advantage, seed=seed, device="cpu", verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=list(ACTOR_HIDDEN), vf=list(CRITIC_HIDDEN)),
                           activation_fn=nn.ReLU, log_std_init=LOG_STD_INIT))


def _callbacks(run_dir: Path, args, n_envs: int):
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class TqdmCallback(BaseCallback):
        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(total=self.locals["total_timesteps"], unit="step", file=sys.stderr, smoothing=0.1)

        def _on_step(self) -> bool:
            self.bar.update(n_envs)
            return True

        def _on_rollout_end(self) -> None:
            buf = self.model.ep_info_buffer
            if buf:
                self.bar.set_postfix(ep_rew=f"{np.mean([e['r'] for e in buf]):.1f}",
                                     ep_len=f"{np.mean([e['l'] for e in buf]):.0f}")

        def _on_training_end(self) -> None:
            self.bar.close()

    cbs = [CheckpointCallback(save_freq=max(1, args.checkpoint_every // n_envs), save_path=str(run_dir / "checkpoints"),
                              name_prefix="ppo")]
    if not args.no_progress:
        cbs.append(TqdmCallback())
    return cbs


def train(args) -> Path:
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor

    from rossgc_mav.core.vehicle import load_vehicle
    from sim.batched_env import BatchedHoverEnv
    from sim.env import EPISODE_STEPS

    torch.set_num_threads(1)
    vehicle = load_vehicle(args.vehicle)
    out = Path(args.out) if args.out else POLICIES / f"{vehicle.name}_raw.npz"
    run_dir = Path(args.run_dir) if args.run_dir else RUNS / f"train-{out.stem}"
    run_dir.mkdir(parents=True, exist_ok=True)
    env = VecMonitor(BatchedHoverEnv(args.n_envs, vehicle, args.episode_steps or EPISODE_STEPS))
    env.seed(args.seed)
    model = make_model(env, args, args.seed)
    model.set_logger(configure(str(run_dir), ["csv"]))
    task = env.venv.task
    if args.lipschitz_aware is not None:
        model.policy.optimizer.register_step_post_hook(
            spectral_projection_hook(model.policy, args.lipschitz_aware, task.action_scale_N))
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=_callbacks(run_dir, args, args.n_envs))
    wall = time.perf_counter() - t0
    model.save(run_dir / "final_sb3.zip")
    summary = save_raw(model, task, vehicle, out, seed=args.seed, wall_s=wall,
                       lipschitz_aware=args.lipschitz_aware)
    summary["run_dir"] = str(run_dir)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))
    return out


def save_raw(model, task, vehicle, out: Path, *, seed: int, wall_s: float, lipschitz_aware: float | None) -> dict:
    """Export the trained actor's mean branch to ``out`` (unscaled, not yet tied to a certificate)."""
    from rossgc_mav.artifacts.policy import save_policy

    W, b = export_weights(model.policy, task.action_scale_N)
    L, L_inf = lipschitz_bounds(W)
    save_policy(out, W, b, lipschitz_lipsdp=L, lipschitz_inf_product=L_inf, scale=1.0, certificate_sha256="",
                vehicle_sha256=vehicle.sha256, nominal_gain=np.asarray(task.K, dtype=float),
                timesteps=int(model.num_timesteps), seed=int(seed),
                train_wall_s=float(wall_s), lipschitz_aware=float(lipschitz_aware or 0.0),
                action_scale_N=float(task.action_scale_N), dt_s=float(task.dt_s))
    return dict(out=str(out), timesteps=int(model.num_timesteps), wall_s=round(wall_s, 1),
                lipschitz_lipsdp=L, lipschitz_inf_product=L_inf)


def export_checkpoint(args) -> Path:
    """Export a saved SB3 model (e.g. a checkpoint of an interrupted run) like the end of train()."""
    from rossgc_mav.core.vehicle import load_vehicle
    from sim.env import HoverTask

    vehicle = load_vehicle(args.vehicle)
    out = Path(args.out) if args.out else POLICIES / f"{vehicle.name}_raw.npz"
    model = _ppo_class().load(args.export_only, device="cpu", custom_objects={"policy_class": _policy_class()})
    summary = save_raw(model, HoverTask.from_vehicle(vehicle), vehicle, out, seed=args.seed, wall_s=float("nan"),
                       lipschitz_aware=args.lipschitz_aware)
    summary["from"] = str(args.export_only)
    print(json.dumps(summary))
    return out


# --- scaling into the certified class -----------------------------------------------------

def _default_certificate() -> Path:
    found = sorted(CERTIFICATES.glob("*.json"))
    if len(found) != 1:
        raise SystemExit(f"--certificate is required ({len(found)} certificates in {CERTIFICATES})")
    return found[0]


def scale_policy(policy_path: str | Path, certificate_path: str | Path, out: str | Path,
                 margin: float = 0.98, up: bool = False) -> dict:
    """Multiply the last layer of a raw policy by s = min(1, margin * L* / L_LipSDP), recompute
    LipSDP on the result and write it with the certificate's sha256. Both bounds are in the
    certificate's state norm (its state_scale, written into the output; None: SI). Raises ValueError
    (writes nothing) if the scaled net's LipSDP bound still exceeds L*."""
    from rossgc_mav.artifacts.certificate import file_sha256
    from rossgc_mav.artifacts.policy import load_policy, same_norm, save_policy
    from rossgc_mav.artifacts.sampled_certificate import load_any_certificate

    if not 0 < margin < 1:
        raise ValueError(f"margin must lie in (0, 1), found {margin}")
    raw = load_policy(policy_path)
    cert = load_any_certificate(certificate_path)  # schema 1 or 2: both state K and L
    # The policy was trained in closed loop with one nominal gain: the certificate must be for it.
    K = raw.extra.get("nominal_gain")
    if K is not None and not np.allclose(np.asarray(K, dtype=float), cert.nominal_gain, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{policy_path}: trained with a nominal gain K other than the one {certificate_path} "
                         f"certifies (vehicle sha256 {str(raw.extra.get('vehicle_sha256', ''))[:12]}… vs "
                         f"{cert.vehicle_sha256[:12]}…): retrain with that vehicle file")
    if str(raw.extra.get("vehicle_sha256", cert.vehicle_sha256)) != cert.vehicle_sha256:
        print(f"note: {policy_path} was trained on vehicle sha256 {str(raw.extra['vehicle_sha256'])[:12]}…, "
              f"{certificate_path} names {cert.vehicle_sha256[:12]}… (same nominal gain)", file=sys.stderr)
    L_star = cert.lipschitz_bound
    norm = getattr(cert, "state_scale", None)  # schema 1: always SI
    # The raw file's stored bound is in its own norm; in another one it says nothing about L*.
    L_raw = raw.lipschitz_lipsdp if same_norm(raw.state_scale, norm) else lipschitz_bounds(raw.weights, norm)[0]
    s = margin * L_star / L_raw if L_raw > 0 else 1.0
    if not up:  # a policy already inside margin * L* is kept as trained unless asked to use the room
        s = min(1.0, s)
    W = [np.array(w) for w in raw.weights]
    b = [np.array(x) for x in raw.biases]
    W[-1], b[-1] = s * W[-1], s * b[-1]
    L_new, L_inf = lipschitz_bounds(W, norm)
    if not L_new <= L_star:
        raise ValueError(f"scaled policy LipSDP bound {L_new:.6g} exceeds L* = {L_star:.6g} of {certificate_path}; "
                         "not exported (lower --margin)")
    extra = {k: v for k, v in raw.extra.items() if k != "state_scale"}
    if norm is not None:
        extra["state_scale"] = norm
    extra.update(raw_policy=str(policy_path), raw_lipschitz_lipsdp=L_raw, certificate_L=L_star)
    save_policy(out, W, b, lipschitz_lipsdp=L_new, lipschitz_inf_product=L_inf, scale=s * raw.scale,
                certificate_sha256=file_sha256(certificate_path), **extra)
    return dict(out=str(out), scale=s, L_raw=L_raw, L_scaled=L_new, L_star=L_star,
                L_inf_product=L_inf, certificate=str(certificate_path))


def run(args) -> int:
    if args.scale_only:
        if not args.policy or not args.out:
            print("rossgc train --scale-only needs --policy and --out", file=sys.stderr)
            return 2
        cert = Path(args.certificate) if args.certificate else _default_certificate()
        try:
            info = scale_policy(args.policy, cert, args.out, args.margin, up=args.scale_up)
        except (ValueError, OSError) as e:
            print(f"rossgc train --scale-only: {e}", file=sys.stderr)
            return 1
        print(json.dumps(info))
        return 0
    if args.export_only:
        export_checkpoint(args)
        return 0
    if args.timesteps <= 0:
        print("--timesteps must be > 0", file=sys.stderr)
        return 2
    train(args)
    return 0
