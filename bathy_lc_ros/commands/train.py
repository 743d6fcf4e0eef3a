"""`bathy-lc train --config YAML --output DIR`: simulate training missions, cut pairs, train the network."""
from __future__ import annotations

import json
import logging
import time
from dataclasses import replace
from pathlib import Path

NAME = "train"
HELP = "train the network on pairs cut from simulated training missions (weighted triplet loss)"
log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    p.add_argument("--config", type=Path, help="TrainingRunConfig YAML (missions + learning)")
    p.add_argument("--output", type=Path, required=True, help="run directory (data cache, checkpoints, weights)")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), help="override learning.train.device")
    p.add_argument("--no-resume", action="store_true", help="start from scratch even if a checkpoint exists")


def mission_pairs(spec: str, index: int, data_cfg, cache_dir: Path, randomize=None, tag: str = "m"):
    """Pairs of one training mission (cached as ``{tag}{index}_*.npz``): ids made unique across missions."""
    from ..learning.dataset import load_pairs, make_split, save_pairs
    from ..sim.mission import georeferenced_cloud, simulate_mission
    from ..sim.presets import get_preset, with_terrain

    preset, seed, *terrain = spec.split(":", 2)
    tr_path, va_path = cache_dir / f"{tag}{index}_train.npz", cache_dir / f"{tag}{index}_val.npz"
    cfg_i = replace(data_cfg, seed=data_cfg.seed + 7919 * index)
    if tr_path.is_file() and va_path.is_file():
        return load_pairs(tr_path, cfg_i), load_pairs(va_path, cfg_i)
    sim_cfg = get_preset(preset)
    if terrain and terrain[0]:
        sim_cfg = with_terrain(sim_cfg, terrain[0])
    if randomize is not None and randomize.enabled:
        from ..sim.randomize import randomized
        sim_cfg = randomized(sim_cfg, int(seed), randomize)
        log.info("mission %s randomised: depth %.0f m, altitude %.0f m, %d beams, %.0f deg swath", spec,
                 sim_cfg.terrain.mean_depth_m, sim_cfg.survey.altitude_m, sim_cfg.mbes.num_beams,
                 sim_cfg.mbes.swath_deg)
    t0 = time.perf_counter()
    mission = simulate_mission(sim_cfg, int(seed), progress=True)
    points, _, track_xy = georeferenced_cloud(mission, use="gt")
    del mission
    split = make_split(points, track_xy, cfg_i)
    offset = (index + 1) * 1_000_000 + (500_000 if tag != "m" else 0)
    fix = lambda pairs: [p._replace(source=p.source._replace(id=p.source.id + offset),
                                    target=p.target._replace(id=p.target.id + offset)) for p in pairs]
    tr, va = fix(split.train), fix(split.val)
    save_pairs(tr_path, tr, cfg_i)
    save_pairs(va_path, va, cfg_i)
    log.info("mission %s: %d train / %d val pairs in %.0f s", spec, len(tr), len(va), time.perf_counter() - t0)
    return tr, va


def run(args) -> int:
    from ..config.base import dump_yaml, load_yaml
    from ..config.training_run import TrainingRunConfig
    from ..learning.train import train

    cfg = load_yaml(TrainingRunConfig, args.config)
    if args.device:
        cfg = replace(cfg, learning=replace(cfg.learning, train=replace(cfg.learning.train, device=args.device)))
    from ..io.outputs import check_writable_dir
    out = args.output
    check_writable_dir(out, "--output")  # before hours of work
    init = cfg.learning.train.init_weights
    if init and init != "default" and not Path(init).is_file():
        from ..cli import UserError
        raise UserError(f"learning.train.init_weights: {init} is not a file (a .safetensors, or 'default')")
    dump_yaml(cfg, out / "run_config.yaml")
    t0 = time.perf_counter()
    train_pairs, val_pairs, per_mission = [], [], []
    for i, spec in enumerate(cfg.missions):
        tr, va = mission_pairs(spec, i, cfg.learning.data, out / "data", cfg.randomize)
        train_pairs += tr
        val_pairs += va
        per_mission.append({"mission": spec, "train_pairs": len(tr), "val_pairs": len(va)})
    heldout = {}
    for i, spec in enumerate(cfg.heldout_missions):  # only their validation strips: never trained on
        _, va = mission_pairs(spec, i, cfg.learning.data, out / "data", cfg.randomize, tag="h")
        heldout[spec] = va
        per_mission.append({"mission": spec, "heldout_pairs": len(va)})
    t_data = time.perf_counter() - t0
    if not train_pairs or not val_pairs:
        from ..cli import UserError
        raise UserError(f"no training/validation pairs were cut ({len(train_pairs)}/{len(val_pairs)}): "
                        "check learning.data (min_raw_points, IoU range) against the missions")
    t1 = time.perf_counter()
    result = train(cfg.learning, train_pairs, val_pairs, out, device=cfg.learning.train.device,
                   resume=not args.no_resume, heldout=heldout)
    info = {"missions": per_mission, "train_pairs": len(train_pairs), "val_pairs": len(val_pairs),
            "data_time_s": round(t_data, 1), "train_time_s": round(time.perf_counter() - t1, 1),
            "best_weights": str(result.best_path) if result.best_path else None,
            "final_weights": str(result.final_path)}
    (out / "run_summary.json").write_text(json.dumps(info, indent=2))
    print(json.dumps(info, indent=2))
    return 0
