"""KL-PPO's env steps per second on Reach with the env groups as Ray actors, against local
process groups of the same layout, side by side in one run (slow-ish).

Both train the policy of ``bench/ppo_speed.py`` (a fresh 256×256 tanh net with gSDE; rollouts
of 256 steps per env, minibatch 256, 5 epochs, no warm-up) on ``--envs`` envs in ``--groups``
groups: local process groups (:class:`irpo_train.envs.vec_env.ProcessGroupVecEnv`, the first group
in this process) and Ray actors (:class:`irpo_train.envs.ray_envs.RayGroupVecEnv`, every group in an
actor). Both stay alive side by side and take turns, one rollout and update (envs × 256 env
steps) each, ``--pairs`` times: each pair's ratio (Ray / local) is of two measurements seconds
apart, which this machine's drifting rates need. Printed: the median rate of each, and the
median and quartiles of the ratios (the target: >= 0.9x).

Then the same on a two-node cluster simulated on this machine (``ray.cluster_utils.Cluster``,
one CPU per node, joined through ``RAY_ADDRESS`` with the project shipped as ``py_modules``):
the actors spread over both nodes (their node ids are printed), against local groups again.

    python bench/ray_envs.py [--envs 8] [--groups 2] [--pairs 20] [--no-cluster]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from ppo_speed import started_model  # bench/ is on sys.path as a script


def _rate(model) -> float:
    """Env steps per second of one rollout and update."""
    steps, began = model.num_timesteps, time.perf_counter()
    model.learn(model.n_steps * model.n_envs, reset_num_timesteps=False)
    return (model.num_timesteps - steps) / (time.perf_counter() - began)


def side_by_side(envs: int, groups: int, pairs: int, update_threads: int) -> dict:
    """Local groups and Ray actors of ``envs`` envs in ``groups`` groups, in turn ``pairs``
    times; which goes first alternates, so neither always follows the other's update."""
    local = started_model(envs, groups, True, update_threads)
    remote = started_model(envs, groups, True, update_threads, executor="ray")
    rates: dict[str, list[float]] = {"local": [], "ray": []}
    try:
        nodes = remote.env.venv.nodes()
        for i in range(pairs):
            order = ("local", "ray") if i % 2 == 0 else ("ray", "local")
            for name in order:
                rates[name].append(_rate(local if name == "local" else remote))
    finally:
        local.env.close()
        remote.env.close()
    return {"rates": rates, "nodes": nodes}


def report(label: str, result: dict, target: float) -> None:
    local, remote = (np.asarray(result["rates"][k]) for k in ("local", "ray"))
    ratios = remote / local
    q1, median, q3 = np.percentile(ratios, [25, 50, 75])
    nodes = sorted({node[:8] for node, _ in result["nodes"]})
    print(f"{label}:", flush=True)
    print(f"  local process groups: median {np.median(local):,.0f} env steps/s")
    print(f"  Ray actors on {len(nodes)} node{'s' * (len(nodes) != 1)} ({', '.join(nodes)}): "
          f"median {np.median(remote):,.0f} env steps/s")
    print(f"  Ray / local: median {median:.2f}x (quartiles {q1:.2f}-{q3:.2f}x over "
          f"{len(ratios)} pairs); target >= {target}x: {'met' if median >= target else 'missed'}",
          flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=8, help="envs (default: %(default)s)")
    parser.add_argument("--groups", type=int, default=2,
                        help="groups: local processes or Ray actors (default: %(default)s)")
    parser.add_argument("--pairs", type=int, default=20,
                        help="turns of one rollout and update each (default: %(default)s)")
    parser.add_argument("--update-threads", type=int, default=2,
                        help="torch's threads in PPO's update (default: %(default)s, as the "
                        "Reach presets)")
    parser.add_argument("--target", type=float, default=0.9,
                        help="the least median ratio Ray / local (default: %(default)s)")
    parser.add_argument("--no-cluster", action="store_true",
                        help="skip the run on a simulated two-node cluster")
    args = parser.parse_args()
    if not 1 <= args.groups <= args.envs or args.pairs < 1:
        parser.error("--groups must be between 1 and --envs, and --pairs at least 1")
    import ray
    from ray.cluster_utils import Cluster

    from irpo_train.envs import ray_cluster

    layout = (f"KL-PPO on Reach, {args.envs} envs in {args.groups} groups, rollouts of 256 "
              f"steps per env, minibatch 256, 5 epochs, {args.update_threads} update threads; "
              f"{args.pairs} pairs of one rollout and update ({args.envs * 256} env steps) each")
    print(layout, flush=True)
    os.environ.pop("RAY_ADDRESS", None)
    report("a local Ray, this machine's CPUs", side_by_side(args.envs, args.groups, args.pairs,
                                                            args.update_threads), args.target)
    ray.shutdown()
    if args.no_cluster:
        return
    nodes = Cluster(initialize_head=True, head_node_args={"num_cpus": 1,
                                                          "include_dashboard": False})
    for _ in range(args.groups - 1):
        nodes.add_node(num_cpus=1)
    os.environ["RAY_ADDRESS"] = nodes.address
    try:
        ray_cluster.connect()
        report(f"a {args.groups}-node cluster on this machine (ray.cluster_utils.Cluster, 1 CPU "
               "per node, joined through RAY_ADDRESS)",
               side_by_side(args.envs, args.groups, args.pairs, args.update_threads), args.target)
    finally:
        ray.shutdown()
        nodes.shutdown()


if __name__ == "__main__":
    main()
