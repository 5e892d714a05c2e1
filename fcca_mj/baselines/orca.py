"""ORCA-F: ORCA collision avoidance (the `pyrvo` package, RVO2) plus formation consensus.

The paper's comparison method. Each robot

1. forms a preferred velocity: goal seeking (speed proportional to the goal
   distance, capped at max_speed) plus a consensus term on the goal triangle,
   `formation_gain * mean_j(teammate_j - desired_j)` (the teammates' offsets
   should equal their offsets in the goal triangle), capped at max_speed;
2. lets ORCA pick the collision-free velocity closest to it, with the K
   observed obstacles and the N-1 teammates as neighbours.

Decentralized: a robot uses only its own observation (`RewardObs` rows of that
robot): relative positions of the K nearest obstacles and their world
velocities, the teammates' relative positions, its own velocity. The
teammates' velocities are not observed; each robot estimates them from its own
observation history (finite differences of the teammates' relative positions
plus its own velocity), which is why the controller keeps a little state between
calls (it detects episode restarts and shape changes and forgets it then).

ORCA is translation invariant, so every robot gets its own small "world" with
itself at the origin; all E x N worlds live side by side (100 m apart, far
beyond the neighbour distance) in ONE persistent `pyrvo.RVOSimulator`, so a
decision costs one or two `do_step` calls plus the Python calls that place the
agents. Only the robot agents search for neighbours and move (the others get
`max_neighbors = 0` and `max_speed = 0`, cost nothing and stay where they are
put, so only the agents in range are placed again each decision; the rest wait
parked far from their robot).

Radii and the safety margin. Footprints are the scenario radii (0.3 m for
robots and obstacles; `robot_radius`, `obstacle_radius`). The margin is extra
surface-to-surface clearance: the robot's ORCA radius is
`robot_radius + safety_margin`, so the combined radius ORCA keeps to an obstacle
is `robot_radius + obstacle_radius + margin` and to a teammate
`2 * robot_radius + margin`. ORCA assumes agents change velocity instantly;
here a robot's velocity follows its command with limited acceleration and
obstacles turn, so with margin 0 a robot grazes obstacles (measured in the authors'
simulator: their ORCA-F with margin 0 collides in 72 % of episodes). Measured here
(planar tier, `complex`, 3 seeds x 300 episodes): margin 0 -> 91.9 % success,
0.05 -> 98.3 %, 0.1 -> 99.6 %, 0.2 -> 99.7 % (fewer hazard entries, a little
slower); with RVO2's reciprocal share (below) margin 0 -> 86.3 %, 0.1 -> 98.7 %.

Non-reciprocal obstacles. RVO2 hard-codes reciprocity: agent A's ORCA
half-plane for neighbour B passes through `v_A + 0.5 u`, where u is the
smallest change of the relative velocity that leaves the velocity obstacle; B
is assumed to do the other half. Obstacles never yield, so a robot that only
does half of u keeps a collision course (it closes the remaining half only by
re-planning at 10 Hz). Giving the obstacle agent `max_speed = 0` does not help:
that only changes the obstacle agent's own new velocity, not A's half-plane.
So, with `obstacle_responsibility = r` (1.0 by default, 0.5 = plain RVO2
reciprocity "as shipped"), the robot takes the share r of u against obstacles:

- pass 1: the plain RVO2 step (obstacles as agents with their observed
  velocities); pyrvo computes every ORCA line; we read the obstacle lines back
  (`get_agent_orca_line`), recovering u = 2 (point - v_A);
- pass 2 (only if r != 0.5): each obstacle is replaced by a co-located stand-in
  agent whose velocity and radius are chosen so that RVO2's collision branch
  produces exactly the half-plane through `v_A + r u` with the same normal; the
  teammates stay reciprocal agents. pyrvo's linear programs (including the
  3-D fallback when the constraints are infeasible) then choose the velocity.

Teammates run the same controller, so reciprocity (share 0.5) holds for them.
"""

from __future__ import annotations

import math

import numpy as np
import pyrvo

from fcca_mj.task.observe import RewardObs

WORLD_SPACING = 100.0  # metres between the robots' private worlds inside the one simulator
_PARK = 40.0  # inactive agents wait this far from their world's robot (beyond any neighbour distance)


class OrcaFController:
    name = "orca-f"

    def __init__(self, safety_margin: float = 0.1, time_horizon: float = 2.0, neighbor_dist: float = 6.0,
                 formation_gain: float = 0.6, goal_gain: float = 2.0, robot_radius: float = 0.3,
                 obstacle_radius: float = 0.3, obstacle_responsibility: float = 1.0,
                 teammate_margin: float | None = None):
        """
        safety_margin: extra surface gap ORCA keeps [m] (added to the robot's ORCA radius).
        time_horizon: ORCA's tau [s]: velocities are collision-free for this long.
        neighbor_dist: neighbours farther than this (centre to centre) are ignored [m].
        formation_gain: weight of the consensus term on the goal triangle [1/s].
        goal_gain: preferred speed = goal_gain * goal distance, capped at max_speed [1/s].
        obstacle_responsibility: the robot's share of the avoidance against obstacles (1: all of it,
            0.5: RVO2's reciprocal half, i.e. ORCA as shipped).
        teammate_margin: surface gap kept to teammates [m]; None: the same as safety_margin.
        """
        if safety_margin < 0 or time_horizon <= 0 or neighbor_dist <= 0:
            raise ValueError("safety_margin must be >= 0, time_horizon and neighbor_dist > 0")
        if not 0.0 < obstacle_responsibility <= 1.0:
            raise ValueError(f"obstacle_responsibility must be in (0, 1], got {obstacle_responsibility}")
        if neighbor_dist > _PARK - 10.0:
            raise ValueError(f"neighbor_dist must be below {_PARK - 10.0} m")
        self.safety_margin = float(safety_margin)
        self.time_horizon = float(time_horizon)
        self.neighbor_dist = float(neighbor_dist)
        self.formation_gain = float(formation_gain)
        self.goal_gain = float(goal_gain)
        self.robot_radius = float(robot_radius)
        self.obstacle_radius = float(obstacle_radius)
        self.obstacle_responsibility = float(obstacle_responsibility)
        self.teammate_margin = float(safety_margin if teammate_margin is None else teammate_margin)
        self.label = f"orca-f(margin={self.safety_margin:.2f})"
        self._sim: pyrvo.RVOSimulator | None = None
        self._layout: tuple | None = None
        self._prev_mates: np.ndarray | None = None
        self.passes = 0  # pyrvo do_step calls so far (diagnostics, and the tests check pyrvo ran)

    # -- the preferred velocity: goal seeking + formation consensus -----------------------------------------
    def preferred_velocity(self, obs: RewardObs) -> np.ndarray:
        """(E, N, 2) preferred world velocity [m/s], norm <= max_speed."""
        vmax = obs.max_speed
        goal = np.asarray(obs.agent.goal, dtype=float)
        dist = np.linalg.norm(goal, axis=-1, keepdims=True)
        v = goal / np.maximum(dist, 1e-9) * np.minimum(vmax, self.goal_gain * dist)
        consensus = (np.asarray(obs.formation.teammates) - np.asarray(obs.formation.desired)).mean(axis=-2)
        v = v + self.formation_gain * consensus
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        return v * np.minimum(1.0, vmax / np.maximum(speed, 1e-9))

    # -- teammates' velocities from the robot's own observation history -----------------------------------
    def _teammate_velocity(self, obs: RewardObs) -> np.ndarray:
        mates = np.asarray(obs.formation.teammates, dtype=float)  # (E, N, N-1, 2)
        v_now = np.asarray(obs.agent.velocity, dtype=float)
        v_prev = np.asarray(obs.previous.velocity, dtype=float)
        prev, self._prev_mates = self._prev_mates, mates.copy()
        if prev is None or prev.shape != mates.shape:
            return np.zeros_like(mates)
        own = 0.5 * (v_now + v_prev)[:, :, None]  # the robot's mean velocity over the last decision
        est = own + (mates - prev) / obs.dt
        # an episode restart: the robot is at rest and was at rest (exact zeros come only from a reset), or the
        # relative positions jumped farther than two robots at full speed can move in one decision
        restart = (v_now == 0).all(-1) & (v_prev == 0).all(-1)
        jump = np.linalg.norm(mates - prev, axis=-1) > 3.0 * obs.max_speed * obs.dt
        return np.where((restart[..., None] | jump)[..., None], 0.0, est)

    # -- the pyrvo simulator ------------------------------------------------------------------------------
    def _build(self, e: int, n: int, k: int) -> None:
        """One simulator holding E*N private worlds of 1 robot + (N-1) teammates + K obstacle slots."""
        w = e * n
        per = n + k
        g = max(1, math.ceil(math.sqrt(w)))
        idx = np.arange(w)
        origin = np.stack([idx % g, idx // g], axis=1) * WORLD_SPACING
        self._origin = origin - origin.mean(axis=0)  # centred: keeps float32 coordinates small
        sim = pyrvo.RVOSimulator()
        # defaults: (neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, radius, max_speed)
        sim.set_agent_defaults(self.neighbor_dist, 0, self.time_horizon, self.time_horizon, self.robot_radius, 0.0)
        offsets = np.stack([np.zeros(per), _PARK + np.arange(per)], axis=1)
        park = (self._origin[:, None] + offsets[None]).reshape(-1, 2)
        for p in park.tolist():
            sim.add_agent(p)
        for i in range(w):
            r = i * per
            sim.set_agent_max_neighbors(r, per - 1)
            sim.set_agent_radius(r, self.robot_radius + self.safety_margin)
            for j in range(1, n):  # teammates: the margin to teammates is carried by their radius
                sim.set_agent_radius(r + j, self.robot_radius + self.teammate_margin - self.safety_margin)
            for j in range(n, per):
                sim.set_agent_radius(r + j, self.obstacle_radius)
        self._sim = sim
        self._vmax = None
        self._park = park.tolist()  # where each agent waits while inactive (and was added)
        self._parked = np.ones(w * per, dtype=bool)
        self._layout = (e, n, k)
        self._per = per

    def act(self, obs: RewardObs) -> np.ndarray:
        """(E, N, 2) actions: the ORCA velocity / max_speed (norm <= 1)."""
        a, o = obs.agent, obs.obstacles
        goal = np.asarray(a.goal)
        squeeze = goal.ndim == 2  # one env's observation (N, ...): treat as E = 1
        if squeeze:
            obs = _add_env_axis(obs)
            a, o = obs.agent, obs.obstacles
        e, n = np.asarray(a.speed).shape
        k = np.asarray(o.mask).shape[-1]
        vmax, dt = float(obs.max_speed), float(obs.dt)
        if self._layout != (e, n, k):
            self._build(e, n, k)
            self._prev_mates = None
        sim, per = self._sim, self._per
        sim.set_time_step(dt)

        pref = self.preferred_velocity(obs)
        v_own = np.nan_to_num(np.asarray(a.velocity, dtype=float))
        mates = np.asarray(obs.formation.teammates, dtype=float)
        v_mates = np.nan_to_num(self._teammate_velocity(obs))
        opos = np.asarray(o.position, dtype=float)
        ovel = np.nan_to_num(np.asarray(o.velocity, dtype=float))
        rel = np.concatenate([np.zeros((e, n, 1, 2)), mates, opos], axis=2)  # (E, N, per, 2)
        vel = np.concatenate([v_own[:, :, None], v_mates, ovel], axis=2)
        active = np.concatenate([np.ones((e, n, n), dtype=bool), np.asarray(o.mask, dtype=bool)], axis=2)
        active &= np.isfinite(rel).all(-1) & (np.linalg.norm(rel, axis=-1) < self.neighbor_dist + 1.0)
        place = (np.nan_to_num(rel) + self._origin.reshape(e, n, 1, 2)).reshape(-1, 2)
        vel = np.where(active[..., None], vel, 0.0).reshape(-1, 2)
        active = active.reshape(-1)
        robots = range(0, e * n * per, per)

        # Agents other than the robots have max_speed 0 and no pref velocity, so do_step leaves their
        # positions alone (it only zeroes their velocities): place only what changed.
        for r, pv in zip(robots, pref.reshape(-1, 2).tolist()):
            sim.set_agent_pref_velocity(r, pv)
        if self._vmax != vmax:
            for r in robots:
                sim.set_agent_max_speed(r, vmax)
            self._vmax = vmax
        for i in np.flatnonzero(~active & ~self._parked).tolist():  # newly inactive: park far away
            sim.set_agent_position(i, self._park[i])
        self._parked = ~active
        idx = np.flatnonzero(active)
        for i, p, v in zip(idx.tolist(), place[idx].tolist(), vel[idx].tolist()):
            sim.set_agent_position(i, p)
            sim.set_agent_velocity(i, v)
        sim.do_step()
        self.passes += 1

        if self.obstacle_responsibility != 0.5 and active.reshape(e * n, per)[:, n:].any():
            stand_ins = self._stand_ins(v_own.reshape(-1, 2), e * n, n, dt)
            if stand_ins:
                vel2 = vel.copy()
                moved = list(robots)
                for i, slot, v, radius in stand_ins:
                    a_id = i * per + slot
                    vel2[a_id] = v
                    place[a_id] = place[i * per]  # on the robot: RVO2's collision branch
                    sim.set_agent_radius(a_id, radius)
                    moved.append(a_id)
                for i, p in zip(moved, place[moved].tolist()):
                    sim.set_agent_position(i, p)
                for i, v in zip(idx.tolist(), vel2[idx].tolist()):
                    sim.set_agent_velocity(i, v)
                sim.do_step()
                self.passes += 1
                for i, slot, _, _ in stand_ins:  # pass 1 of the next decision places them again
                    sim.set_agent_radius(i * per + slot, self.obstacle_radius)
        out = np.array([sim.get_agent_velocity(r).to_tuple() for r in robots], dtype=float).reshape(e, n, 2)
        out = np.nan_to_num(out) / vmax
        norm = np.linalg.norm(out, axis=-1, keepdims=True)
        out = out / np.maximum(norm, 1.0)
        return out[0] if squeeze else out

    def _stand_ins(self, v_own: np.ndarray, w: int, n: int, dt: float) -> list:
        """Stand-ins for the obstacle neighbours so that pass 2 gives the robot the share r of u.

        Reads pass 1's ORCA line of every (robot, obstacle neighbour) pair: point P, direction d, so
        u = 2 (P - v_A) and the allowed side is n = (-d_y, d_x). The stand-in sits on the robot (distance 0
        < R: RVO2's collision branch, where the half-plane is {v : (v - v_A - (R/dt - |w|)/2 n') . n' >= 0}
        with w = v_A - v_B' and n' = w / |w|). Choosing v_B' = v_A - |w| n with |w| = R/dt - 2c,
        c = r (u . n), and a combined radius R = r_robot + 2 dt (|c| + 1) (so |w| > 0) gives exactly the
        half-plane through v_A + r u with normal n. Returns [(world, slot, velocity, radius), ...].
        """
        sim, per = self._sim, self._per
        r_robot = self.robot_radius + self.safety_margin
        share = self.obstacle_responsibility
        out = []
        for i in range(w):
            r = i * per
            va_x, va_y = v_own[i]
            for ln in range(sim.get_agent_num_orca_lines(r)):
                slot = sim.get_agent_agent_neighbor(r, ln) - r
                if slot < n:  # a teammate: stays reciprocal
                    continue
                (dx, dy), (px, py) = sim.get_agent_orca_line(r, ln)  # pyrvo returns (direction, point)
                nx, ny = -dy, dx
                c = share * 2.0 * ((px - va_x) * nx + (py - va_y) * ny)
                radius = 2.0 * dt * (abs(c) + 1.0)
                wlen = (r_robot + radius) / dt - 2.0 * c
                out.append((i, slot, (va_x - wlen * nx, va_y - wlen * ny), radius))
        return out


def _add_env_axis(obs: RewardObs) -> RewardObs:
    """A single env's RewardObs (leading axis N) as a batch of one env."""
    parts = {}
    for name in ("agent", "formation", "obstacles", "events", "previous"):
        group = getattr(obs, name)
        parts[name] = type(group)(**{k: np.asarray(v)[None] for k, v in vars(group).items()})
    return RewardObs(**parts, dt=obs.dt, max_speed=obs.max_speed, goal_tolerance=obs.goal_tolerance,
                     hazard_distance=obs.hazard_distance, step=obs.step)
