"""``cosim train``, ``cosim eval`` and ``cosim train-features`` (wired in by :func:`register`).

User errors raise :class:`~cosim.errors.CosimError` (the CLI prints one line and exits 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cosim.errors import CosimError

TRAIN_ALGOS = ("pan-eac", "gnn-eac", "nfm-eac", "pan-oac", "gnn-oac", "sac", "td3", "ddpg", "eac-td3")


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, n))


def _positive(name: str, v: int) -> int:
    if v <= 0:
        raise CosimError(f"{name} must be > 0, got {v}")
    return v


def cmd_train(args: argparse.Namespace) -> int:
    from cosim.fmeac.train import TrainConfig, Trainer

    _threads(args.threads)
    _positive("--steps", args.steps)
    _positive("--checkpoint-every", args.checkpoint_every)
    overrides: dict[str, Any] = {}
    if args.set:
        for item in args.set:
            if "=" not in item:
                raise CosimError(f"--set expects KEY=VALUE (JSON value), got {item!r}")
            k, v = item.split("=", 1)
            try:
                overrides[k] = json.loads(v)
            except json.JSONDecodeError:
                overrides[k] = v
    if args.learning_starts is not None:
        overrides["learning_starts"] = args.learning_starts
    out = args.out or f"runs/{args.algo}-s{args.seed}"
    tc = TrainConfig(algo=args.algo, maps=args.maps, steps=args.steps, seed=args.seed, out=out,
                     checkpoint_every=args.checkpoint_every, pan_weights=args.pan_weights, algo_overrides=overrides,
                     progress=not args.no_progress, tensorboard=not args.no_tensorboard)
    try:
        trainer = Trainer(tc, resume=args.resume)
    except TypeError as exc:  # an unknown --set key
        raise CosimError(f"bad --set: {exc}") from None
    res = trainer.run()
    print(f"trained {args.algo} seed {args.seed}: {res['steps']} steps, {res['episodes']} episodes, "
          f"{res['wall_s']:.0f} s -> {res['final']}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from cosim.envs.maps import resolve_maps
    from cosim.envs.urban import env_config_dict, urban_config_from_dict
    from cosim.fmeac.evaluate import evaluate, plot_trajectories
    from cosim.fmeac.policy import Policy
    from cosim.fmeac.train import make_env

    _threads(args.threads)
    _positive("--episodes", args.episodes)
    policy = Policy.load(args.policy)
    maps = resolve_maps(args.maps)
    if not maps:
        raise CosimError("--maps names no map")
    trained = env_config_dict(urban_config_from_dict(policy.env_config))  # fills fields older checkpoints lack
    env_ov = {k: v for k, v in trained.items() if k not in ("feature_dim", "keep_finished")}
    env = make_env(",".join(maps), policy.feature_dim, env_ov)
    try:
        if env.n_uav != policy.n_uav:
            raise CosimError(f"the policy was trained for {policy.n_uav} UAVs; map {maps[0]} has {env.n_uav}")
        res = evaluate(policy, env, maps, episodes=args.episodes, seed=args.seed)
        pp = Path(args.policy)
        if args.out:
            out = Path(args.out)
        elif (pp.parent / "checkpoint.pt").is_file():  # a run folder: eval/ beside its checkpoints
            out = pp.parent / "eval"
        else:  # a shipped policy file: eval-NAME/ in the working directory
            out = Path(f"eval-{pp.stem}")
        out.mkdir(parents=True, exist_ok=True)
        rows = [{k: v for k, v in r.items() if k not in ("paths", "dest")} for r in res["episodes"]]
        (out / "eval.json").write_text(json.dumps({"policy": str(args.policy), "maps": list(maps),
                                                   "summary": res["summary"], "episodes": rows}, indent=2))
        if not args.no_plot:
            best = max(res["episodes"], key=lambda r: r["reward"])
            plot_trajectories(env, best, out / "trajectories.png",
                              f"{policy.meta.get('algo', '')} on {best['map']}: reward {best['reward']:.0f}")
    finally:
        env.close()
    s = res["summary"]
    for r in rows:
        ct = "-" if r["completion_time_s"] is None else f"{r['completion_time_s']:.0f} s"
        print(f"{r['map']:<10} reward {r['reward']:9.1f}  r_hat {r['reward_secondary']:8.1f}  QoS "
              f"{r['mean_qos']:.3f}  completion {ct:>6}  success {r['success_rate']:.2f}  {','.join(r['outcomes'])}")
    print(f"mean over {s['episodes']} episodes: reward {s['reward']:.1f}, r_hat {s['reward_secondary']:.1f}, "
          f"QoS {s['mean_qos']:.3f}, success {s['success_rate']:.2f} -> {out}")
    return 0


def cmd_train_features(args: argparse.Namespace) -> int:
    from cosim.fmeac.pan_train import PANTrainConfig, train_pan

    _threads(args.threads)
    if args.model != "pan":
        raise CosimError(f"only the PAN is pre-trained (the GNN trains with the RL losses), got {args.model!r}")
    _positive("--epochs", args.epochs)
    _positive("--episodes-per-map", args.episodes_per_map)
    cfg = PANTrainConfig(maps=args.maps, episodes_per_map=args.episodes_per_map, epochs=args.epochs,
                         seed=args.seed, latent=args.latent, out=args.out)
    meta = train_pan(cfg, progress=not args.no_progress)
    print(f"PAN: {meta['samples']} point arrays from {', '.join(meta['maps'])}; holdout eq. 11 loss "
          f"{meta['final_holdout_loss']:.4f} (mean predictor {meta['mean_predictor_holdout_loss']:.4f}); "
          f"beta_P {1 / meta['latent_rms']:.3f} -> {args.out} (sha256 {meta['sha256'][:12]})")
    return 0


def register(subparsers: argparse._SubParsersAction) -> dict[str, argparse.ArgumentParser]:
    """Add ``train``, ``eval`` and ``train-features`` to the ``cosim`` sub-command parsers."""
    p = subparsers.add_parser("train", help="train an FM-EAC / baseline policy on a map set",
                              description="Train PAN-EAC, GNN-EAC, their ablations or SAC on the urban env "
                                          "(progress bar, CSV + TensorBoard logs, atomic checkpoints, --resume).")
    p.add_argument("--algo", choices=TRAIN_ALGOS, default="pan-eac", help="algorithm (default: pan-eac)")
    p.add_argument("--maps", default="train", help="map set name or comma list (default: train = city-0..2)")
    p.add_argument("--steps", type=int, default=20_000, help="env steps (default: 20000)")
    p.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    p.add_argument("--out", default=None, help="run folder (default: runs/ALGO-sSEED)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--checkpoint-every", type=int, default=2000, help="env steps between checkpoints")
    p.add_argument("--learning-starts", type=int, default=None, help="env steps of random actions first")
    p.add_argument("--pan-weights", default="checkpoints/pan.pt", help="PAN weights (pan-* algorithms)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override an algorithm hyperparameter (JSON value), e.g. --set batch_size=128")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-tensorboard", action="store_true", help="CSV logs only")
    p.set_defaults(func=cmd_train)

    e = subparsers.add_parser("eval", help="evaluate a trained policy on (held-out) maps",
                              description="Run a checkpoint's deterministic policy on maps; print metrics, write "
                                          "eval.json and a 3D trajectory PNG.")
    e.add_argument("--policy", required=True, metavar="CKPT", help="a checkpoint (final.pt or a shipped .pt)")
    e.add_argument("--maps", default="test", help="map set name or comma list (default: test = city-3..9)")
    e.add_argument("--episodes", type=int, default=1, help="episodes per map (default: 1)")
    e.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    e.add_argument("--out", default=None,
                   help="output folder (default: RUN/eval for a run's checkpoint, else ./eval-NAME)")
    e.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    e.add_argument("--no-plot", action="store_true", help="skip the trajectory PNG")
    e.set_defaults(func=cmd_eval)

    f = subparsers.add_parser("train-features", help="pre-train a feature model (PAN, Algorithm 2)",
                              description="Generate a point-array dataset from the maps and pre-train the PAN "
                                          "(eq. 11); the weights are then frozen by pan-eac / pan-oac.")
    f.add_argument("model", choices=("pan",), help="feature model to pre-train")
    f.add_argument("--maps", default="train", help="map set name or comma list (default: train)")
    f.add_argument("--episodes-per-map", type=int, default=6, help="dataset episodes per map (default: 6)")
    f.add_argument("--epochs", type=int, default=40, help="training epochs (default: 40)")
    f.add_argument("--latent", type=int, default=16, help="latent width = f_e width (default: 16)")
    f.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    f.add_argument("--out", default="checkpoints/pan.pt", help="output weights (default: checkpoints/pan.pt)")
    f.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    f.add_argument("--no-progress", action="store_true", help="quiet")
    f.set_defaults(func=cmd_train_features)
    return {"train": p, "eval": e, "train-features": f}
