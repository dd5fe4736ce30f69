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

The mapping (docs/maniskill.md has the measurements behind each choice):
  * frames: ManiSkill's world x, y are the PushT domain's (the goal at (-0.156, -0.1), yaw
    5 pi / 3, the T's frame `create_tee`'s); the pusher is the stick's TCP, the block's yaw
    ManiSkill's own `quat_to_z_euler` of the T's quaternion (what its success raster uses);
  * the planning model: the PushT domain with ManiSkill's constants (FAITHFUL_PHYSICS: 8 mm
    stick, stick-T friction 1.65, no walls, 5 substeps of 10 ms per action) and ManiSkill's own
    success raster (`success: maniskill`), so a plan that ends solved is solved in ManiSkill's
    eyes; the trained model is unchanged;
  * time: one pachs action (a 2 cm pusher displacement) per 50 ms control step when it pushes
    the T; up to --free-per-step (3) actions per step while the pusher keeps clear of the T;
  * servo: `pd_ee_pose` (absolute TCP pose in the robot's root frame) with the TCP held at
    --tcp-z (5 mm) and the xy target led by the tracking error, target = w + g (w - tcp), with
    g = --servo-gain (1.5) on free moves and --contact-gain (3) on pushes; the stick straight
    down, except on pushes away from the robot (+x), where it leans by --push-tilt (0.3 rad)
    about y: straight, such a push stalls (the tip dips and the stick wedges against the T);
  * commitment: after every step the rest of a solved plan is re-simulated from the observed
    state (POST /v1/simulate) and followed while it still reaches the goal; a plan that did
    not reach the goal gives --horizon actions; then pachs plans again from the observed state.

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

# The planning model made faithful to the live PushT-v1 (docs/maniskill.md): one action per
# 50 ms control step (5 substeps of 10 ms), the stick's 8 mm radius, PhysX's combined
# stick-T friction 1.65 (T 3, stick 0.3, averaged), and an open table (no walls).
FAITHFUL_PHYSICS = {"substeps": 5, "walls": False, "pusher_radius": 0.008, "friction": 1.65}
# The planning workspace: the PushT domain's ([-0.46, -0.42, 0.16, 0.32], PushTConfig::default())
# widened by 4 to 10 cm where the arm reaches, since ManiSkill's table has no walls and a T
# pushed past our old bounds must still be a state the planner accepts.
WORKSPACE = [-0.50, -0.52, 0.20, 0.42]
CLIMB_Z = 0.02  # a TCP above this (the T is 4 cm tall) after a step: the stick rode onto the T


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


def _die_with_parent():
    """In the server's process before exec (Linux): SIGTERM when the bridge dies, however it
    dies, so that a killed bridge leaves no `pachs serve` behind."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class Server:
    """`pachs serve` on 127.0.0.1 (any free port), started and stopped by the bridge."""

    def __init__(self, binary: str, weights: str | None, log_path: str | None):
        cmd = [binary, "serve", "--addr", "127.0.0.1:0", "--max-concurrent", "2"]
        if weights:
            cmd += ["--weights", f"pusht={weights}"]
        self.log = open(log_path, "w") if log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=_die_with_parent)
        self.url = None
        seen = []
        for line in self.proc.stderr:
            seen.append(line)
            if self.log is not subprocess.DEVNULL:
                self.log.write(line)
                self.log.flush()
            if "listening on " in line:
                self.url = line.split("listening on ")[1].split()[0]
                break
        if self.url is None:
            self.stop()
            rest = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"`{' '.join(cmd)}` did not start listening:\n{''.join(seen)}{rest}")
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
    u.goal_z_rot = yaw  # what its dense reward compares with (success uses the transform)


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
        self.first_success_step = None
        self.debt = [0.0, 0.0]
        self.success = False
        self.inter_area = 0.0

    def tcp(self):
        return self.u.agent.tcp.pose.p[0].numpy().astype(float)

    def state(self) -> list:
        """(pusher x, y, block x, y, yaw): the PushT domain's state layout."""
        p = self.tcp()
        # The yaw as ManiSkill's success raster turns the T (`quat_to_z_euler`, 2 acos(q_w sign(q_z))):
        # the yaw about world z for a T flat on the table, ManiSkill's own reading of a tipped one.
        b = self.maniskill_tee()
        return [p[0], p[1], b[0], b[1], wrap(b[2])]

    def maniskill_tee(self) -> list:
        """The T's (x, y, yaw) as ManiSkill itself reads it (`quat_to_z_euler`, in [0, 2 pi))."""
        t = self.u.tee.pose
        return [float(t.p[0, 0]), float(t.p[0, 1]), float(self.u.quat_to_z_euler(t.q)[0])]

    def final_success(self) -> bool:
        """ManiSkill's own `evaluate()` of the scene as it is now."""
        return bool(self.u.evaluate()["success"][0])

    def block_tilt_deg(self) -> float:
        w, x, y, z = (float(v) for v in self.u.tee.pose.q[0].numpy())
        r22 = 1 - 2 * (x * x + y * y)
        return math.degrees(math.acos(max(-1.0, min(1.0, r22))))

    def step_to(self, w, contact: bool = False) -> dict:
        """One control step towards the planar waypoint `w` (world x, y). A `contact` step (the
        planning model moves the block) servos harder and carries the motion the stick still owes
        the plan from the last contact step (at most --debt-max): a stick that stalls against
        the T, as pushes away from the robot do under PhysX's friction, is pushed on with a
        growing force instead of being commanded 2 cm from wherever it stalled."""
        import numpy as np
        import torch

        cur = self.tcp()
        if contact:
            w = [w[0] + self.debt[0], w[1] + self.debt[1]]
            g = self.args.contact_gain
        else:
            g = self.args.servo_gain
        tx = w[0] + g * (w[0] - cur[0])
        ty = w[1] + g * (w[1] - cur[1])
        target = np.array([tx, ty, self.args.tcp_z]) - self.base
        # The stick straight down; on a contact step with a push away from the robot (+x),
        # leaned about y by up to --push-tilt (the pushing posture that keeps such a push from
        # stalling: straight, the stick's tip dips and the push stalls against the T).
        d = [w[0] - cur[0], w[1] - cur[1]]
        ux = d[0] / (math.hypot(*d) or 1.0)
        tilt = self.args.push_tilt * max(0.0, ux) if contact else 0.0
        a = np.concatenate([target, [math.pi, tilt, 0.0]])
        _, _, term, trunc, info = self.env.step(torch.tensor(a, dtype=torch.float32)[None])
        self.steps += 1
        if info["success"][0] and self.first_success_step is None:
            self.first_success_step = self.steps
        self.debt = [0.0, 0.0]
        if contact and self.args.debt_max > 0:
            now = self.tcp()
            d = [w[0] - now[0], w[1] - now[1]]
            n = math.hypot(*d)
            if n > self.args.debt_max:
                d = [v * self.args.debt_max / n for v in d]
            self.debt = d
        self.success = bool(info["success"][0])
        self.inter_area = float(self.u.pseudo_render_intersection()[0])
        return {"terminated": bool(term[0]), "truncated": bool(trunc[0])}


# ---------------------------------------------------------------------------------------------
# the closed loop


def problem_for(args, state: list, inst: dict | None, margin: float = 0.0) -> dict:
    cfg = {
        "workspace": WORKSPACE,
        "start": {"pusher": state[0:2], "block": {"x": state[2], "y": state[3], "yaw": state[4]}},
        "goal": inst["goal"] if inst else {"x": -0.156, "y": -0.1, "yaw": 5 * math.pi / 3},
        "obstacles": inst["obstacles"] if inst and args.variant == "obstacles" else [],
        "success": args.success,
        "success_overlap": 0.9 + margin,
        "physics": dict(json.loads(args.physics)),
        "max_displacement": args.max_displacement,
    }
    return {"domain": "pusht", "pusht": cfg}


EMPTY_RETRIES = 2  # searches retried with a fresh seed when one returns no action
NUDGES = 10  # most 2 mm nudges of the pusher before the bridge gives up on a state


def nudge(state: list, k: int) -> list:
    """`state` with the pusher moved k * 2 mm away from the T's origin and clamped into the
    workspace (the planning model's pusher radius, 1 cm, from each bound)."""
    px, py, bx, by = state[:4]
    dx, dy = px - bx, py - by
    n = math.hypot(dx, dy) or 1.0
    px, py = px + 0.002 * k * dx / n, py + 0.002 * k * dy / n
    r = 0.0105
    px = min(max(px, WORKSPACE[0] + r), WORKSPACE[2] - r)
    py = min(max(py, WORKSPACE[1] + r), WORKSPACE[3] - r)
    return [px, py, *state[2:]]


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
        e = closed_loop(args, client, robot, seed, inst)
        if obstacles:
            # Where the scene's obstacles are, read back from ManiSkill.
            e["obstacles_in_scene"] = [
                [float(b.pose.p[0, 0]), float(b.pose.p[0, 1])] for b in env.unwrapped.pachs_bodies
            ]
        return e
    finally:
        env.close()


def free_flags(states: list) -> list:
    """Per action of a plan (its model states): whether the planning model leaves the block
    where it is (the pusher keeps clear of the T)."""
    return [is_free(states[j], states[j + 1]) for j in range(len(states) - 1)]


def parallel(a: list, b: list) -> bool:
    """Two actions in nearly the same direction (within about 18 degrees)."""
    na, nb = math.hypot(*a), math.hypot(*b)
    return na > 0 and nb > 0 and (a[0] * b[0] + a[1] * b[1]) / (na * nb) >= 0.95


def closed_loop(args, client: Pachs, robot: Robot, seed: int, inst) -> dict:
    t_episode = time.time()
    plans, searches_solved, planning_time = 0, 0, 0.0
    simulate_calls, simulate_errors, kept = 0, [], 0
    nudges, climbs, empty, model_goals = 0, 0, 0, 0
    solved_lengths = []  # actions of each solved search's plan, in order
    ends = None
    trace = []
    # The plan being followed: its actions, the planning model's states along them (the first
    # is the state it was planned or re-simulated from) and each action's free flag.
    plan_actions: list = []
    plan_states: list = []
    plan_free: list = []
    plan_solved = False
    taken_from_plan = 0
    state = robot.state()
    mapping_error = 0.0

    def search(state, margin=0.0):
        nonlocal plans, searches_solved, planning_time, nudges, mapping_error
        params = {"threads": args.threads, "seed": seed * 1000 + plans}
        t0 = time.time()
        sent = state
        for k in range(NUDGES + 1):
            try:
                rep = client.plan(problem_for(args, sent, inst, margin), args.algo, args.budget_s, params)
                break
            except PachsError as e:
                # The stick can stand where the planning model's pusher may not (a disc of the
                # model's radius that reaches into the T or past a workspace bound): plan from
                # the nearest state the domain accepts, the pusher nudged 2 mm further each
                # time away from the T's origin and into the workspace.
                if e.status != 400 or '"invalid_problem"' not in e.body or k == NUDGES:
                    raise
                sent = nudge(state, k + 1)
                nudges += 1
        planning_time += time.time() - t0
        plans += 1
        searches_solved += bool(rep.get("solved"))
        p = rep["plan"]
        if rep.get("solved"):
            solved_lengths.append(len(p["actions"]))
        # The plan's first state is the state sent: the state mapping holds over the wire.
        mapping_error = max(mapping_error, max(abs(a - b) for a, b in zip(p["states"][0], sent)))
        return p["actions"], p["states"], bool(rep.get("solved"))

    on_track = True  # every observation since the plan began matched the model's prediction
    while robot.steps < args.max_steps and not robot.success:
        # A fresh search when there is no plan, and when a plan has had its horizon: a plan
        # that did not reach the goal always, a solved one under `replan` when it went off its
        # prediction (under `track` a solved plan is checked after every step instead).
        horizon_over = taken_from_plan >= args.horizon and (
            not plan_solved or (args.commit == "replan" and not on_track))
        if not plan_actions or horizon_over:
            try:
                plan_actions, plan_states, plan_solved = search(state)
                if plan_solved and not plan_actions:
                    # The model's goal test passes where ManiSkill's did not (the raster's 0.9
                    # boundary, float32, a tilted T): ask for a little more overlap.
                    model_goals += 1
                    plan_actions, plan_states, plan_solved = search(state, margin=0.03)
            except PachsError as e:
                ends = f"plan-refused: {e.body[:200]}"
                break
            plan_free = free_flags(plan_states)
            taken_from_plan = 0
            on_track = True
            if not plan_actions:
                # As `pachs closed-loop` does: a search that returned no action is retried with
                # a fresh seed, twice, before the episode ends.
                empty += 1
                if empty > EMPTY_RETRIES:
                    ends = "no-plan"
                    break
                continue
            empty = 0
        # One control step: the next action, and with it further actions while every one of
        # them keeps clear of the T (with --straight-groups, also in the first one's direction,
        # so that the straight chord the servo drives is the planned path), up to
        # --free-per-step; actions that push the T: up to --contact-per-step.
        n = 1
        while n < len(plan_actions):
            free = all(plan_free[: n + 1]) and (not args.straight_groups or all(
                parallel(plan_actions[0], a) for a in plan_actions[1: n + 1]))
            if n + 1 > (args.free_per_step if free else args.contact_per_step):
                break
            n += 1
        step_free = all(plan_free[:n])
        target = plan_states[n][0:2]
        predicted = plan_states[n]
        before = state
        robot.step_to(target, contact=not step_free)
        observed = robot.state()
        trace.append({"before": before, "target": target, "predicted": predicted, "observed": observed,
                      "tcp_z": float(robot.tcp()[2]), "free": step_free,
                      "actions": n, "executed": plan_actions[:n], "inter_area": robot.inter_area,
                      "maniskill_tee": robot.maniskill_tee(), "success": robot.success})
        plan_actions, plan_states, plan_free = plan_actions[n:], plan_states[n:], plan_free[n:]
        taken_from_plan += n
        state = observed
        if robot.tcp()[2] > CLIMB_Z and not robot.success and robot.steps < args.max_steps:
            # The stick rode up onto the T: one step back off it, away from the T's origin,
            # then plan afresh from wherever that leaves the T.
            p, b = observed[:2], observed[2:4]
            d = math.hypot(p[0] - b[0], p[1] - b[1]) or 1.0
            robot.step_to([p[0] + 0.025 * (p[0] - b[0]) / d, p[1] + 0.025 * (p[1] - b[1]) / d])
            climbs += 1
            state = robot.state()
            trace.append({"before": observed, "back_off": True, "observed": state, "actions": 0,
                          "tcp_z": float(robot.tcp()[2]), "inter_area": robot.inter_area,
                          "maniskill_tee": robot.maniskill_tee(), "success": robot.success})
            plan_actions = []
            continue
        if robot.success or not plan_actions:
            continue
        on_track = on_track and not off(observed, predicted, args.track_tolerance)
        if not on_track and plan_solved and args.commit == "track":
            try:
                sim = client.simulate(problem_for(args, observed, inst), plan_actions)
            except PachsError as e:
                # The observed state cannot start a search (or the service failed): replan.
                simulate_errors.append(e.body[:200])
                plan_actions = []
                continue
            simulate_calls += 1
            ends_near = sim["refused_at"] is None and sim["distance_to_goal"][-1] <= args.track_slack
            if sim["goal_at"] is not None or ends_near:
                # The rest still reaches the goal from here: follow it (to its first goal state).
                end = sim["goal_at"] if sim["goal_at"] is not None else len(sim["states"]) - 1
                plan_states = sim["states"][: end + 1]
                plan_actions = plan_actions[: len(plan_states) - 1]
                plan_free = free_flags(plan_states)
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
        "simulate_errors": simulate_errors,
        "plans_kept": kept,
        "first_solved_plan_actions": solved_lengths[0] if solved_lengths else None,
        "median_solved_plan_actions": sorted(solved_lengths)[len(solved_lengths) // 2] if solved_lengths else None,
        "nudges": nudges,
        "climbs": climbs,
        "model_goals": model_goals,
        "inter_area": round(robot.inter_area, 4),
        "maniskill_success_final": robot.final_success(),
        "block_tilt_deg": round(robot.block_tilt_deg(), 2),
        "first_success_step": robot.first_success_step,
        "state_mapping_error": mapping_error,
        "wall_s": round(time.time() - t_episode, 2),
        "trace": trace if args.trace else None,
    }


# ---------------------------------------------------------------------------------------------


RUN_SETTINGS = ("variant", "algo", "budget_s", "horizon", "commit", "track_tolerance", "track_slack",
                "max_steps", "free_per_step", "straight_groups", "contact_per_step", "servo_gain", "contact_gain",
                "debt_max", "push_tilt", "tcp_z", "max_displacement", "success", "physics", "threads", "weights")


def run_key(args) -> str:
    """A digest of what decides an episode: this driver's source, the pachs binary and the
    settings (not the seeds, the output or the logging)."""
    import hashlib

    h = hashlib.sha256()
    with open(os.path.abspath(__file__), "rb") as f:
        h.update(f.read())
    with open(args.pachs, "rb") as f:
        h.update(hashlib.sha256(f.read()).digest())
    h.update(json.dumps({k: getattr(args, k) for k in RUN_SETTINGS}, sort_keys=True).encode())
    return h.hexdigest()[:16]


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
    ap.add_argument("--commit", choices=["track", "replan"], default="track",
                    help="track: after every step, follow a solved plan while its re-simulated rest "
                         "reaches the goal; replan: plan again after each horizon unless every "
                         "observation matched the prediction (the paper's protocol)")
    ap.add_argument("--track-tolerance", type=float, default=1e-3,
                    help="observed-vs-predicted difference (m, rad) below which a plan is followed as is")
    ap.add_argument("--track-slack", type=float, default=0.0,
                    help="how near the goal (pose distance, m) a committed plan's re-simulated rest may end "
                         "and still be followed (its last actions are replanned when the robot gets there)")
    ap.add_argument("--max-steps", type=int, default=100, help="ManiSkill's episode limit")
    ap.add_argument("--free-per-step", type=int, default=3,
                    help="most pusher moves clear of the T executed in one control step")
    ap.add_argument("--straight-groups", type=int, default=0,
                    help="1: group free moves into one step only when they run in one direction "
                         "(measured: 31/40 on the fixed goal, against 34/40 without)")
    ap.add_argument("--contact-per-step", type=int, default=1,
                    help="most pusher moves that touch the T executed in one control step")
    ap.add_argument("--servo-gain", type=float, default=1.5)
    ap.add_argument("--contact-gain", type=float, default=3.0,
                    help="the servo's lead in steps where the planning model moves the block")
    ap.add_argument("--debt-max", type=float, default=0.0,
                    help="most unrealised stick motion (m) carried from one contact step to the next")
    ap.add_argument("--push-tilt", type=float, default=0.3,
                    help="the stick's lean (rad, about y) on contact steps pushing +x, scaled by the push's x share")
    ap.add_argument("--max-displacement", type=float, default=0.02,
                    help="the planning model's pusher travel per unit action, metres (PushTConfig's; "
                         "the model was trained at 0.02)")
    ap.add_argument("--tcp-z", type=float, default=0.005, help="the TCP's height, metres")
    ap.add_argument("--success", choices=["maniskill", "exact"], default="maniskill",
                    help="the planning problem's success rule")
    ap.add_argument("--physics", default=json.dumps(FAITHFUL_PHYSICS),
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

    # Episodes already in --out are reused only when they were run by the same driver, the
    # same pachs binary and the same settings (the key below); a file of another key is
    # refused rather than mixed into this run's results.
    key = run_key(args)
    done = {}
    if args.out and os.path.exists(args.out):
        with open(args.out) as f:
            lines = f.read().split("\n")
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                e = json.loads(line)
            except json.JSONDecodeError:
                if i >= len(lines) - 2:
                    break  # a last line cut short (a stopped run): run that seed again
                raise
            if e.get("key") != key:
                print(f"{args.out} holds episodes of another driver, binary or settings "
                      f"(key {e.get('key')}, this run's {key}): move it away or pick another --out",
                      file=sys.stderr)
                return 2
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
            e = {k: v for k, v in e.items() if v is not None} | {"key": key}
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
