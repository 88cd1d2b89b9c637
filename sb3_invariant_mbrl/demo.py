"""
The quickstart job: train SACSVG on Pendulum-v1 for a few minutes on a CPU and show that it learned.

``python -m sb3_invariant_mbrl.demo`` prints the evaluation return before and after training, writes
TensorBoard logs under ``runs/`` and saves the model, so ``SACSVG.load`` can pick it up. Every option, the output
folder and the env (continuous actions) are checked before any work: a bad one is one ``error:`` line, exit status 2.
"""

import argparse
import time
from pathlib import Path

import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_invariant_mbrl.algorithms.sac_svg import SACSVG
from sb3_invariant_mbrl.cli_args import OneLineErrorParser, check_writable, env_id, nonnegative_int, positive_int
from sb3_invariant_mbrl.trainers import TRAINERS

#: A CPU-sized SAC-SVG(3): reference algorithm and learning rates, smaller networks and fewer model updates.
CPU_CONFIG = dict(
    horizon=3,
    learning_rate=1e-3,
    batch_size=256,
    learning_starts=1000,
    value_expansion_starts=2000,
    model_gradient_steps=1,
    model_batch_size=256,
    policy_kwargs=dict(net_arch=[128, 128]),
    dynamics_kwargs=dict(encoder_hidden=(128,), latent_dim=128, gru_hidden=128, gru_layers=1),
    reward_net_arch=[128, 128],
    termination_net_arch=[64],
)


def build_parser() -> argparse.ArgumentParser:
    """The demo's options, each checked when parsed (one ``error:`` line, exit status 2)."""
    parser = OneLineErrorParser(
        prog="python -m sb3_invariant_mbrl.demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", type=env_id, default="Pendulum-v1", help="Gymnasium env id (default: Pendulum-v1)")
    parser.add_argument("--steps", type=positive_int, default=8000, help="environment steps to train (default: 8000)")
    parser.add_argument(
        "--trainer", choices=sorted(TRAINERS), default="mle", help="world-model trainer: a model_trainer name (default: mle)"
    )
    parser.add_argument("--seed", type=nonnegative_int, default=0)
    parser.add_argument("--output-dir", type=Path, default=Path("runs"), help="TensorBoard logs and the saved model go here")
    parser.add_argument("--eval-episodes", type=positive_int, default=5)
    parser.add_argument("--no-progress-bar", action="store_true")
    return parser


def build_model(parser: argparse.ArgumentParser, args: argparse.Namespace) -> SACSVG:
    """The demo's SACSVG, after the output folder is checked; what SACSVG refuses (a discrete env) is one line too."""
    try:
        check_writable(args.output_dir, folder=True)
        return SACSVG(
            args.env, model_trainer=args.trainer, seed=args.seed, tensorboard_log=str(args.output_dir), verbose=0, **CPU_CONFIG
        )
    except (TypeError, ValueError) as error:
        parser.error(f"{error}".rstrip("."))


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    th.set_num_threads(min(2, th.get_num_threads()))

    model = build_model(parser, args)
    eval_env = model.get_env()
    before, before_std = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
    print(f"{args.env}: evaluation return before training: {before:.1f} +/- {before_std:.1f}")
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=not args.no_progress_bar, tb_log_name=f"SACSVG_{args.trainer}")
    seconds = time.perf_counter() - start
    after, after_std = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
    print(f"{args.env}: evaluation return after {args.steps} steps ({seconds:.0f} s): {after:.1f} +/- {after_std:.1f}")
    path = args.output_dir / f"sac_svg_{args.env}_{args.trainer}.zip"
    model.save(path)
    print(f"saved the model to {path}; TensorBoard logs: tensorboard --logdir {args.output_dir}")


if __name__ == "__main__":
    main()
