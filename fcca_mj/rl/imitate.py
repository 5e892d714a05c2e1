"""Behaviour cloning with DAgger: the shared actor learns to imitate a classic controller (ORCA-F by default).

A warm start for `fcca-mj train --init-from`, not a method of its own: a policy fine-tuned from it is
labelled "PPO from BC(<controller>)" in every table, never "PPO from scratch".

DAgger (Ross et al., 2011): round 0 lets the teacher drive; every later round lets the current student
drive and the teacher label the states the student visits, so the student learns to recover from its
own mistakes. The teacher sees the same local observation as the student (the K nearest obstacles,
the teammates, the goal), so the student can match it. Only the actor is fitted (mean action, MSE);
the critic keeps its initialization and learns in the PPO fine-tuning.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from fcca_mj.baselines import make_controller
from fcca_mj.progress import progress_bar
from fcca_mj.rl.evaluate import evaluate, policy_actor, write_json_atomic
from fcca_mj.rl.policy_files import save_policy
from fcca_mj.rl.train import TrainConfig, build_model
from fcca_mj.task.env import FCCAVecEnv
from fcca_mj.task.scenario import load_scenario

ACTOR_INPUTS = ("agent", "obstacles", "obstacle_mask")


def collect(vec: FCCAVecEnv, teacher, student, steps: int) -> dict[str, np.ndarray]:
    """`steps` team steps driven by the student (or the teacher if student is None), labelled by the teacher."""
    task = vec.task
    buf: dict[str, list] = {k: [] for k in (*ACTOR_INPUTS, "action")}
    for _ in range(steps):
        obs = task.policy_obs()
        label = teacher.act(task.last_obs)
        for k in ACTOR_INPUTS:
            buf[k].append(obs[k].reshape(-1, *obs[k].shape[2:]))
        buf["action"].append(label.reshape(-1, 2).astype(np.float32))
        drive = label if student is None else student(task)
        _, _, term, trunc, _ = task.step(drive)
        ended = np.flatnonzero(term | trunc)
        if len(ended):
            task.reset(ended)
    return {k: np.concatenate(v) for k, v in buf.items()}


def fit(policy, data: dict[str, np.ndarray], epochs: int, batch_size: int, lr: float, seed: int) -> float:
    """MSE between the actor's mean action and the teacher's; returns the last epoch's mean loss."""
    actor, head = policy.features_extractor.actor, policy.action_net
    params = list(actor.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    tensors = {k: torch.as_tensor(v) for k, v in data.items()}
    n = len(tensors["action"])
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order, loss_sum, batches = torch.randperm(n, generator=gen), 0.0, 0
        for start in range(0, n, batch_size):
            idx = order[start:start + batch_size]
            mean = head(actor(tensors["agent"][idx], tensors["obstacles"][idx], tensors["obstacle_mask"][idx]))
            loss = torch.mean((mean - tensors["action"][idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            loss_sum, batches = loss_sum + loss.item(), batches + 1
        loss_sum /= max(batches, 1)
    return loss_sum


def imitate(cfg: TrainConfig, out: str | Path, controller: str = "orca-f", margin: float = 0.1, rounds: int = 6,
            steps_per_round: int = 1500, epochs: int = 10, lr: float = 1e-3, eval_episodes: int = 40,
            progress: bool = True) -> dict:
    """Fit the actor of `cfg`'s PPO model to `controller` with DAgger; write policy.zip, imitate.json, eval.json."""
    run = Path(out)
    if cfg.action_space != "continuous":
        raise ValueError("imitate fits the mean of a continuous action (MSE to the teacher's velocity); "
                         "action_space 'discrete' has no mean to fit: use action_space=continuous")
    if (run / "policy.zip").exists():
        raise FileExistsError(f"{run} already holds a policy; choose another --out")
    scenario = load_scenario(cfg.scenario)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    kwargs = {"safety_margin": margin} if controller == "orca-f" else {}
    teacher = make_controller(controller, **kwargs)
    vec = FCCAVecEnv(scenario, cfg.tier, n_envs=cfg.n_envs, seed=cfg.seed, end_on_collision=True)
    model = build_model(cfg, vec)
    vec.task.reset()
    data: dict[str, np.ndarray] | None = None
    log = []
    t0 = time.perf_counter()
    for r in progress_bar(iterable=range(rounds), desc="dagger", unit="round", disable=not progress):
        student = None if r == 0 else policy_actor(model)
        new = collect(vec, teacher, student, steps_per_round)
        data = new if data is None else {k: np.concatenate([data[k], new[k]]) for k in data}
        loss = fit(model.policy, data, epochs, cfg.batch_size, lr, cfg.seed + r)
        m = evaluate(scenario, cfg.tier, policy_actor(model), "bc", seeds=[cfg.seed], n_per_seed=eval_episodes,
                     progress=False)["metrics"]
        log.append({"round": r, "samples": int(len(data["action"])), "loss": loss, "success_rate": m["success_rate"],
                    "collision_rate": m["collision_rate"], "formation_error": m["formation_error"]})
        tqdm.write(f"round {r}: {len(data['action'])} samples, loss {loss:.4f}, success {m['success_rate']:.2f}")
    save_policy(model, run)
    label = getattr(teacher, "label", teacher.name)
    final = evaluate(scenario, cfg.tier, policy_actor(model), f"bc:{label}", seeds=[cfg.seed], n_per_seed=100,
                     progress=progress, out=run / "eval.json")
    summary = {"teacher": label, "config": cfg.model_dump(), "rounds": log, "wall_s": time.perf_counter() - t0,
               "success_rate": final["metrics"]["success_rate"]}
    write_json_atomic(run / "imitate.json", summary)
    return summary
