#!/usr/bin/env python3
"""ManiSkill PushT-v1 episodes executed by ManiSkill, planned by `pachs serve` over HTTP.

Each episode: reset ManiSkill with the episode's seed, read the stick's TCP and the T's pose,
plan with pachs (POST /v1/plan) on a PushT problem made from them, and execute the plan one
action per control step through a TCP servo; after every step observe again and commit to the
plan while it still works: its rest is re-simulated from the observed state (POST
/v1/simulate) and followed while it still reaches the goal in the planning model; otherwise,
or after `--horizon` actions of a plan that did not reach the goal, plan again from the
observed state. ManiSkill's own `info["success"]` ends the episode, and so does its step
limit (100 control steps).

The mapping (see docs/maniskill.md for the measurements behind each choice):
  * frames: ManiSkill's world x, y are the PushT domain's (the goal at (-0.156, -0.1), yaw
    5 pi / 3, the T's frame `create_tee`'s); the pusher is the stick's TCP, the block's yaw
    2 atan2(q_z, q_w) of the T's quaternion;
  * time: one pachs action (a 2 cm pusher displacement) per 50 ms control step, the planning
    model's physics set to 5 substeps of 10 ms (ManiSkill: 100 Hz physics, 20 Hz control);
    actions whose pusher stays clear of the T ("free" moves, --free-per-step) may share a step;
  * servo: `pd_ee_pose` (absolute TCP pose in the robot's root frame) with the stick held
    vertical at a fixed height (--tcp-z), the xy target led by --servo-gain times the
    tracking error: target = w + g (w - tcp). The stick's tilt under `pd_ee_delta_pos` is
    what made pushes away from the robot (+x) jam;
  * success: the planning problem's `success` is `maniskill` (the 64 x 64 raster ManiSkill's
    own `pseudo_render_intersection` computes), so a plan that ends solved is solved in
    ManiSkill's eyes.

Variants: `fixed` is PushT-v1 as it is (seed k decides the T's start). `random` moves the goal
T (its pose and the success raster's frame) to our random variant's goal for instance seed k;
`obstacles` puts the T at our obstacle variant's start for instance seed k and adds its boxes
and discs as static bodies (4 cm tall) to the scene: the model never saw them.

Prints one JSON object: {"episodes": [{"seed", "success", "steps", "plans",
"planning_time_s", ...}], "summary": {...}, "config": {...}}. The exit code is 0 whenever the
episodes ran, whatever they scored.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import urllib.error
import urllib.request

ACTION_M = 0.02  # metres of pusher displacement per unit action (PushTConfig.max_displacement)
WORKSPACE = [-0.46, -0.42, 0.16, 0.32]  # the PushT domain's, PushTConfig::default()


# ---------------------------------------------------------------------------------------------
# pachs over HTTP


class PachsError(RuntimeError):
    """An HTTP error answer of `pachs serve`, with its JSON body."""

    def __init__(self, status: int, body: str):
        super().__init__(f"pachs serve answered {status}: {body}")
        self.status = status
        self.body = body


class Pachs:
    """A client of `pachs serve` (standard library only)."""

    def __init__(self, url: str, timeout_s: float = 120.0):
        self.url = url.rstrip("/")
        self.timeout_s = timeout_s

    def post(self, path: str, body: dict) -> dict:
        req = urllib.request.Request(
            self.url + path,
            data=json.dumps(body).encode(),
            headers={"Content-Type": "application/json"},
            method="POST",
        )
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:
            raise PachsError(e.code, e.read().decode(errors="replace")) from None

    def get(self, path: str) -> dict:
        with urllib.request.urlopen(self.url + path, timeout=self.timeout_s) as r:
            return json.loads(r.read())

    def plan(self, problem: dict, algorithm: str, budget_s: float, params: dict) -> dict:
        body = dict(problem, algorithm=algorithm, budget={"time_limit_s": budget_s})
        if params:
            body["params"] = params
        return self.post("/v1/plan", body)

    def simulate(self, problem: dict, actions: list) -> dict:
        return self.post("/v1/simulate", {"problem": problem, "actions": actions})


class Server:
    """`pachs serve` on 127.0.0.1 (any free port), started and stopped by the bridge."""

    def __init__(self, binary: str, weights: str | None, log_path: str | None):
        cmd = [binary, "serve", "--addr", "127.0.0.1:0", "--max-concurrent", "2"]
        if weights:
            cmd += ["--weights", f"pusht={weights}"]
        self.log = open(log_path, "w") if log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.url = None
        t0 = time.time()
        for line in self.proc.stderr:
            if self.log is not subprocess.DEVNULL:
                self.log.write(line)
                self.log.flush()
            if "listening on " in line:
                self.url = line.split("listening on ")[1].split()[0]
                break
            if time.time() - t0 > 120:
                break
        if self.url is None:
            self.stop()
            raise RuntimeError(f"`{' '.join(cmd)}` did not start listening")
        # Keep draining its stderr so that it never blocks on a full pipe.
        import threading

        def drain():
            for line in self.proc.stderr:
                if self.log is not subprocess.DEVNULL:
                    self.log.write(line)
                    self.log.flush()

        threading.Thread(target=drain, daemon=True).start()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()


# ---------------------------------------------------------------------------------------------
# our variants' instances (goal, obstacles, start) from `pachs pusht instances --instance-seed`


def pachs_instance(binary: str, variant: str, seed: int) -> dict:
    out = subprocess.run(
        [binary, "pusht", "instances", "--variant", variant, "--instance-seed", str(seed)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out)["instances"][0]


# ---------------------------------------------------------------------------------------------
# ManiSkill


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def yaw_of(q) -> float:
    """Yaw of a (w, x, y, z) quaternion about world z."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def make_env(variant: str, obstacles: list, control_mode: str = "pd_ee_pose"):
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers PushT-v1)

    if not obstacles:
        return gym.make(
            "PushT-v1",
            obs_mode="state_dict",
            sim_backend="physx_cpu",
            render_backend="cpu",
            num_envs=1,
            control_mode=control_mode,
        )
    return gym.make(
        "PachsPushTObstacles-v1",
        obs_mode="state_dict",
        sim_backend="physx_cpu",
        render_backend="cpu",
        num_envs=1,
        control_mode=control_mode,
        pachs_obstacles=obstacles,
    )


def register_obstacle_env():
    """PushT-v1 plus static boxes and discs (built in `_load_scene`, as ManiSkill wants)."""
    import numpy as np
    import sapien
    from mani_skill.envs.tasks.tabletop.push_t import PushTEnv
    from mani_skill.utils.registration import register_env

    class PachsPushTObstacles(PushTEnv):
        HEIGHT = 0.04  # as tall as the T

        def __init__(self, *args, pachs_obstacles=(), **kwargs):
            self.pachs_obstacles = list(pachs_obstacles)
            super().__init__(*args, **kwargs)

        def _load_scene(self, options: dict):
            super()._load_scene(options)
            self.pachs_bodies = []
            h = self.HEIGHT / 2
            for i, o in enumerate(self.pachs_obstacles):
                b = self.scene.create_actor_builder()
                mat = sapien.render.RenderMaterial(base_color=[0.2, 0.2, 0.8, 1])
                if o["type"] == "box":
                    half = [o["half"][0], o["half"][1], h]
                    b.add_box_collision(half_size=half)
                    b.add_box_visual(half_size=half, material=mat)
                    yaw = o.get("yaw", 0.0)
                    q = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
                else:
                    # A cylinder's axis is its local x: turn it upright.
                    b.add_cylinder_collision(radius=o["radius"], half_length=h)
                    b.add_cylinder_visual(radius=o["radius"], half_length=h, material=mat)
                    q = [math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0]
                b.initial_pose = sapien.Pose(p=[o["center"][0], o["center"][1], h], q=q)
                self.pachs_bodies.append(b.build_static(name=f"pachs_obstacle_{i}"))

    try:
        register_env("PachsPushTObstacles-v1", max_episode_steps=100)(PachsPushTObstacles)
    except Exception:  # registered already
        pass
    _ = np


def set_goal(env, goal: list):
    """Moves the goal T and the frame of ManiSkill's success raster (`world_to_goal_trans`,
    computed once in `_load_scene` from the class's fixed goal) to `goal` = (x, y, yaw)."""
    import torch
    from mani_skill.utils.structs import Pose

    u = env.unwrapped
    x, y, yaw = goal
    q = torch.tensor([[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]], dtype=torch.float32)
    u.goal_tee.set_pose(Pose.create_from_pq(p=torch.tensor([[x, y, 1e-3]]), q=q))
    t = torch.eye(3)
    t[0, 0], t[0, 1], t[1, 0], t[1, 1] = math.cos(yaw), -math.sin(yaw), math.sin(yaw), math.cos(yaw)
    t[0, 2], t[1, 2] = x, y
    u.world_to_goal_trans = torch.linalg.inv(t).to(u.device)


def set_block(env, pose: list):
    import torch
    from mani_skill.utils.structs import Pose

    u = env.unwrapped
    x, y, yaw = pose
    q = torch.tensor([[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]], dtype=torch.float32)
    u.tee.set_pose(Pose.create_from_pq(p=torch.tensor([[x, y, 0.04 / 2 + 1e-3]]), q=q))
    u.tee.set_linear_velocity(torch.zeros((1, 3)))
    u.tee.set_angular_velocity(torch.zeros((1, 3)))


class Robot:
    """Reads ManiSkill's state and moves the stick's TCP to planar waypoints."""

    def __init__(self, env, args):
        self.env = env
        self.u = env.unwrapped
        self.args = args
        self.base = self.u.agent.robot.pose.p[0].numpy().astype(float)
        self.steps = 0
        self.success = False
        self.inter_area = 0.0

    def tcp(self):
        return self.u.agent.tcp.pose.p[0].numpy().astype(float)

    def state(self) -> list:
        """(pusher x, y, block x, y, yaw): the PushT domain's state layout."""
        p = self.tcp()
        t = self.u.tee.pose
        b = t.p[0].numpy().astype(float)
        return [p[0], p[1], b[0], b[1], wrap(yaw_of(t.q[0].numpy()))]

    def block_tilt_deg(self) -> float:
        w, x, y, z = (float(v) for v in self.u.tee.pose.q[0].numpy())
        r22 = 1 - 2 * (x * x + y * y)
        return math.degrees(math.acos(max(-1.0, min(1.0, r22))))

    def step_to(self, w) -> dict:
        """One control step towards the planar waypoint `w` (world x, y)."""
        import numpy as np
        import torch

        cur = self.tcp()
        g = self.args.servo_gain
        tx = w[0] + g * (w[0] - cur[0])
        ty = w[1] + g * (w[1] - cur[1])
        target = np.array([tx, ty, self.args.tcp_z]) - self.base
        a = np.concatenate([target, [math.pi, 0.0, 0.0]])  # the stick straight down
        _, _, term, trunc, info = self.env.step(torch.tensor(a, dtype=torch.float32)[None])
        self.steps += 1
        self.success = bool(info["success"][0])
        self.inter_area = float(self.u.pseudo_render_intersection()[0])
        return {"terminated": bool(term[0]), "truncated": bool(trunc[0])}


# ---------------------------------------------------------------------------------------------
# the closed loop


def problem_for(args, state: list, inst: dict | None) -> dict:
    cfg = {
        "workspace": WORKSPACE,
        "start": {"pusher": state[0:2], "block": {"x": state[2], "y": state[3], "yaw": state[4]}},
        "goal": inst["goal"] if inst else {"x": -0.156, "y": -0.1, "yaw": 5 * math.pi / 3},
        "obstacles": inst["obstacles"] if inst and args.variant == "obstacles" else [],
        "success": args.success,
        "physics": dict(json.loads(args.physics)),
    }
    return {"domain": "pusht", "pusht": cfg}


def is_free(state: list, nxt: list) -> bool:
    """An action whose predicted block does not move (the pusher stayed clear of the T)."""
    return all(abs(a - b) < 1e-9 for a, b in zip(state[2:], nxt[2:]))


def off(a: list, b: list, tol: float) -> bool:
    return any(abs(x - y) > tol for x, y in zip(a[:4], b[:4])) or abs(wrap(a[4] - b[4])) > tol


def run_episode(args, client: Pachs, seed: int, binary: str) -> dict:
    inst = None
    if args.variant in ("random", "obstacles"):
        inst = pachs_instance(binary, args.variant, seed)
    obstacles = inst["obstacles"] if inst and args.variant == "obstacles" else []
    env = make_env(args.variant, obstacles)
    try:
        env.reset(seed=seed)
        if inst:
            g = inst["goal"]
            set_goal(env, [g["x"], g["y"], g["yaw"]])
        if args.variant == "obstacles":
            b = inst["start"]["block"]
            set_block(env, [b["x"], b["y"], b["yaw"]])
            env.unwrapped.scene.step()  # settle the T on the table for one physics step
        robot = Robot(env, args)
        return closed_loop(args, client, robot, seed, inst)
    finally:
        env.close()


def closed_loop(args, client: Pachs, robot: Robot, seed: int, inst) -> dict:
    t_episode = time.time()
    plans, searches_solved, planning_time = 0, 0, 0.0
    simulate_calls, kept = 0, 0
    ends = None
    trace = []
    plan_actions: list = []
    plan_states: list = []
    plan_solved = False
    taken_from_plan = 0
    state = robot.state()
    step_success = []
    mapping_error = 0.0

    def search(state):
        nonlocal plans, searches_solved, planning_time
        problem = problem_for(args, state, inst)
        params = {"threads": args.threads, "seed": seed * 1000 + plans}
        t0 = time.time()
        rep = client.plan(problem, args.algo, args.budget_s, params)
        planning_time += time.time() - t0
        plans += 1
        searches_solved += bool(rep.get("solved"))
        p = rep["plan"]
        # The plan's first state is the state we sent: the state mapping holds.
        nonlocal mapping_error
        mapping_error = max(mapping_error, max(abs(a - b) for a, b in zip(p["states"][0], state)))
        return p["actions"], p["states"], bool(rep.get("solved")), rep

    on_track = True  # the last observation matched the plan's prediction
    while robot.steps < args.max_steps and not robot.success:
        # A fresh search when there is no plan; when a plan that did not reach the goal has had
        # its horizon; and when a solved plan has had its horizon off its prediction under
        # `replan` (under `track` a solved plan is checked after every step instead).
        horizon_over = taken_from_plan >= args.horizon and (not plan_solved or (
            args.commit != "track" and not on_track))
        if not plan_actions or horizon_over:
            try:
                plan_actions, plan_states, plan_solved, rep = search(state)
            except PachsError as e:
                ends = f"plan-refused: {e.body[:200]}"
                break
            taken_from_plan = 0
            on_track = True
            if not plan_actions:
                ends = "no-plan"
                break
        # One control step: the next action, and further free moves when allowed.
        n = 1
        while (
            n < args.free_per_step
            and n < len(plan_actions)
            and is_free(plan_states[n - 1], plan_states[n])
            and is_free(plan_states[n], plan_states[n + 1])
        ):
            n += 1
        target = plan_states[n][0:2]
        predicted = plan_states[n]
        robot.step_to(target)
        step_success.append(robot.success)
        observed = robot.state()
        trace.append({"target": target, "predicted": predicted, "observed": observed,
                      "tcp_z": float(robot.tcp()[2]), "free": n > 1 or is_free(state, predicted)})
        plan_actions = plan_actions[n:]
        plan_states = plan_states[n:]
        taken_from_plan += n
        state = observed
        if robot.success or not plan_actions:
            continue
        plan_states[0] = observed
        on_track = on_track and not off(observed, predicted, args.track_tolerance)
        if not on_track and plan_solved and args.commit == "track":
            try:
                sim = client.simulate(problem_for(args, observed, inst), plan_actions)
            except PachsError:
                plan_actions = []  # the observed state cannot start a search: replan
                continue
            simulate_calls += 1
            if sim["goal_at"] is not None and sim["refused_at"] is None:
                # The rest still reaches the goal from here: follow it (to its first goal state).
                plan_states = sim["states"][: sim["goal_at"] + 1]
                plan_actions = plan_actions[: len(plan_states) - 1]
                kept += 1
                on_track = True
            else:
                plan_actions = []  # it no longer does: search now
    if ends is None:
        ends = "success" if robot.success else "step-limit"
    return {
        "seed": seed,
        "success": robot.success,
        "steps": robot.steps,
        "plans": plans,
        "planning_time_s": round(planning_time, 3),
        "end": ends,
        "solved_searches": searches_solved,
        "simulate_calls": simulate_calls,
        "plans_kept": kept,
        "inter_area": round(robot.inter_area, 4),
        "first_success_step": next((i + 1 for i, s in enumerate(step_success) if s), None),
        "state_mapping_error": mapping_error,
        "wall_s": round(time.time() - t_episode, 2),
        "trace": trace if args.trace else None,
    }


# ---------------------------------------------------------------------------------------------


def parse_seeds(s: str) -> list:
    a, _, b = s.partition("-")
    a, b = int(a), int(b or a)
    if b < a:
        raise argparse.ArgumentTypeError(f"--seeds {s}: the range is empty")
    return list(range(a, b + 1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", choices=["fixed", "random", "obstacles"], default="fixed")
    ap.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-9"), help="A-B, inclusive")
    ap.add_argument("--algo", default="pachs", help="as `pachs closed-loop --algo`")
    ap.add_argument("--budget-s", type=float, default=3.0, help="wall-clock budget per plan")
    ap.add_argument("--horizon", type=int, default=10,
                    help="actions taken from a plan that does not reach the goal before replanning")
    ap.add_argument("--commit", choices=["track", "replan", "none"], default="track",
                    help="track: follow a solved plan while its re-simulated rest reaches the goal; "
                         "replan: plan again whenever the observed state is off the prediction; "
                         "none: execute each plan's horizon blind")
    ap.add_argument("--track-tolerance", type=float, default=1e-3,
                    help="observed-vs-predicted difference (m, rad) below which a plan is followed as is")
    ap.add_argument("--max-steps", type=int, default=100, help="ManiSkill's episode limit")
    ap.add_argument("--free-per-step", type=int, default=1,
                    help="most pusher moves clear of the T executed in one control step")
    ap.add_argument("--servo-gain", type=float, default=1.5)
    ap.add_argument("--tcp-z", type=float, default=0.0185, help="the TCP's height, metres")
    ap.add_argument("--success", choices=["maniskill", "exact"], default="maniskill",
                    help="the planning problem's success rule")
    ap.add_argument("--physics", default='{"substeps": 5, "walls": false}',
                    help="the planning problem's PhysicsParams (JSON)")
    ap.add_argument("--threads", type=int, default=2, help="search threads")
    ap.add_argument("--server", help="a running `pachs serve` (default: start one)")
    ap.add_argument("--pachs", default=os.environ.get("PACHS_BIN", "target/release/pachs"))
    ap.add_argument("--weights", help="PushT weights for the server it starts")
    ap.add_argument("--server-log", help="where the started server's log goes")
    ap.add_argument("--out", help="append each episode as a JSON line here; seeds already there are skipped")
    ap.add_argument("--trace", action="store_true", help="keep each step's target, prediction and observation")
    ap.add_argument("--json", action="store_true", help="print the JSON object (the default output)")
    ap.add_argument("--progress", action="store_true", help="a line per episode on stderr")
    args = ap.parse_args(argv)
    if args.variant == "obstacles":
        register_obstacle_env()

    done = {}
    if args.out and os.path.exists(args.out):
        with open(args.out) as f:
            for line in f:
                if line.strip():
                    e = json.loads(line)
                    done[e["seed"]] = e
    server = None
    url = args.server
    if url is None:
        server = Server(args.pachs, args.weights, args.server_log)
        url = server.url
    client = Pachs(url)
    episodes = []
    t0 = time.time()
    try:
        for i, seed in enumerate(args.seeds):
            if seed in done:
                episodes.append(done[seed])
                continue
            e = run_episode(args, client, seed, args.pachs)
            e = {k: v for k, v in e.items() if v is not None}
            episodes.append(e)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(e) + "\n")
            if args.progress:
                n_ok = sum(x["success"] for x in episodes)
                print(f"[{i + 1}/{len(args.seeds)}] seed {seed}: {'success' if e['success'] else e['end']} "
                      f"in {e['steps']} steps, {e['plans']} plans; {n_ok}/{len(episodes)} so far "
                      f"({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    finally:
        if server:
            server.stop()
    n = len(episodes)
    ok = [e for e in episodes if e["success"]]
    steps = sorted(e["steps"] for e in ok)
    out = {
        "episodes": episodes,
        "summary": {
            "variant": args.variant,
            "algo": args.algo,
            "episodes": n,
            "successes": len(ok),
            "success_rate": len(ok) / n if n else 0.0,
            "median_steps_of_successes": steps[len(steps) // 2] if steps else None,
        },
        "config": {k: v for k, v in vars(args).items() if k not in ("seeds",)}
        | {"seeds": [args.seeds[0], args.seeds[-1]]},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
