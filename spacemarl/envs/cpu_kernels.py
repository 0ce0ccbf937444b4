"""Fused CPU kernels (numba) for SatelliteEnv: one pass over each world per step.

They compute exactly the geometry the torch reference path in ``satellite_env.py`` computes
(dynamics, observations, graph, contacts, goal distances; the tests run both backends side by side),
but write every output straight into its batch-first tensor instead of building ~40 intermediate
tensors. Nothing here knows a task: goals come in as an array (from the task file, in torch), and
rewards and success are computed from the outputs (goal distances, arrivals, contacts) by the env's
one torch scoring code. Each kernel has a serial and a ``prange`` (multi-threaded) entry
point over the same function of a block of worlds; all arrays are batch-first and C-contiguous:

    state [B, E, 4]  (x, y, vx, vy) of agents, then landmarks, then obstacles
    goals [B, N, 2]  each agent's goal (any strides: a view of the landmarks where they are the goals)
    acc   [C, B, N]  per-agent episode accumulators, channel first (spacemarl/envs/metrics.py)
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from spacemarl.envs.config import INFO_MODES
from spacemarl.envs.metrics import (BURNS, COLL_EVENTS, COLL_STEPS, CONNECTED, DISTANCE, FIRST_ARRIVAL, LAST_AWAY,
                                    REACHED)
from spacemarl.utils.jit import njit_cached

# info modes enter the kernels as their index in the config's tuple
INFO_GLOBAL, INFO_GRAPH = INFO_MODES.index("global"), INFO_MODES.index("graph")
# Work items of the multi-threaded kernels: contiguous blocks of worlds (a few per thread).
CHUNKS = 16

def _compiled(**options):
    """numba.njit(nogil=True) with an on-disk cache where numba finds a writable cache location, else
    compiled per process (the shared ``spacemarl.utils.jit.njit_cached``)."""
    return njit_cached(nogil=True, **options)


_jit = _compiled()
# The bodies below loop over a block of worlds inside one call and index arrays directly, never
# taking views (``a[b, i]``): a call or a view per world costs reference-count updates (atomic
# operations), several times the arithmetic they wrap.


@_jit
def _advance_worlds(lo, hi, state, phi, burn, gamma, action, n, p0, p1, contact_force, contact_margin,
                    collide, collision_dist, step_len, scratch):
    """Advance worlds lo..hi-1 one step: agents burn (and feel MPE contact forces), passive entities coast."""
    e = state.shape[1]
    for b in range(lo, hi):
        # scratch[b, i]: 0-1 agent i's old position, 2-5 its state increment
        for i in range(n):
            scratch[b, i, 0] = state[b, i, 0]
            scratch[b, i, 1] = state[b, i, 1]
            a = action[b, i]
            for k in range(4):
                scratch[b, i, 2 + k] = burn[a, k]
        if contact_force > 0.0:
            for i in range(n):
                fx = 0.0
                fy = 0.0
                for j in range(e):
                    if not collide[i, j]:
                        continue
                    dx = state[b, j, 0] - state[b, i, 0]
                    dy = state[b, j, 1] - state[b, i, 1]
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-9)
                    x = -(d - collision_dist) / contact_margin
                    pen = (x if x > 20.0 else math.log1p(math.exp(x))) * contact_margin
                    mag = contact_force * pen / d
                    fx -= mag * dx
                    fy -= mag * dy
                for k in range(4):
                    scratch[b, i, 2 + k] += gamma[k, 0] * fx + gamma[k, 1] * fy
        for j in range(e):
            if j >= n and not (p0 <= j < p1):
                continue
            s0, s1, s2, s3 = state[b, j, 0], state[b, j, 1], state[b, j, 2], state[b, j, 3]
            for r in range(4):
                v = phi[r, 0] * s0 + phi[r, 1] * s1 + phi[r, 2] * s2 + phi[r, 3] * s3
                state[b, j, r] = v + scratch[b, j, 2 + r] if j < n else v
        for i in range(n):
            dx = state[b, i, 0] - scratch[b, i, 0]
            dy = state[b, i, 1] - scratch[b, i, 1]
            step_len[b, i] = math.sqrt(dx * dx + dy * dy)


@_jit
def _first_invalid_action(action, n_actions):
    """Flat index of the first action outside 0..n_actions-1, or -1 when all are valid."""
    flat = action.reshape(-1)
    for k in range(flat.shape[0]):
        if flat[k] < 0 or flat[k] >= n_actions:
            return k
    return -1


@_jit
def advance_serial(state, phi, burn, gamma, action, n, p0, p1, contact_force, contact_margin, collide,
                   collision_dist, step_len, scratch):
    """Step every world; returns -1, or (stepping nothing) the flat index of the first invalid action."""
    bad = _first_invalid_action(action, burn.shape[0])
    if bad >= 0:
        return bad
    _advance_worlds(0, state.shape[0], state, phi, burn, gamma, action, n, p0, p1, contact_force, contact_margin,
                    collide, collision_dist, step_len, scratch)
    return -1


@_compiled(parallel=True)
def advance_parallel(state, phi, burn, gamma, action, n, p0, p1, contact_force, contact_margin, collide,
                     collision_dist, step_len, scratch):
    bad = _first_invalid_action(action, burn.shape[0])
    if bad >= 0:
        return bad
    n_worlds = state.shape[0]
    chunk = (n_worlds + CHUNKS - 1) // CHUNKS
    for c in nb.prange(CHUNKS):
        _advance_worlds(c * chunk, min(n_worlds, (c + 1) * chunk), state, phi, burn, gamma, action, n, p0, p1,
                        contact_force, contact_margin, collide, collision_dist, step_len, scratch)
    return -1


@_jit
def _observe_worlds(lo, hi, state, goals, n, noise, sigma, info_mode, goal_keep, rho, obs, feat, edge, edist,
                    score, t, acc, comm, prev_contact, collide, agent_agent, action, step_len, collision_dist,
                    goal_radius, goal_dist, at_goal, first, contacts, steps_per_episode, done):
    """Observations of worlds lo..hi-1 and each agent's distance to its goal; with ``score``, also
    contacts, arrivals (at_goal, first), the backend's accumulators and the done flags (returns how
    many worlds are done). Goals, rewards and success are the task file's, in torch (SatelliteEnv)."""
    e = state.shape[1]
    n_done = 0
    graph = info_mode == INFO_GRAPH
    noisy = noise.shape[0] > 0
    for b in range(lo, hi):
        comm_b = 0
        for i in range(n):
            px, py, vx, vy = state[b, i, 0], state[b, i, 1], state[b, i, 2], state[b, i, 3]
            ox, oy, ovx, ovy = px, py, vx, vy  # the agent's own state as it observes it
            if noisy:
                ox += noise[b, i, 0] * sigma[i]
                oy += noise[b, i, 1] * sigma[i]
                ovx += noise[b, i, 2] * sigma[i]
                ovy += noise[b, i, 3] * sigma[i]
            obs[b, i, 0] = ovx
            obs[b, i, 1] = ovy
            obs[b, i, 2] = ox
            obs[b, i, 3] = oy
            obs[b, i, 4] = goals[b, i, 0] - ox
            obs[b, i, 5] = goals[b, i, 1] - oy
            gx = goals[b, i, 0] - px
            gy = goals[b, i, 1] - py
            goal_dist[b, i] = math.sqrt(gx * gx + gy * gy)
            if info_mode == INFO_GLOBAL:
                col = 6
                for j in range(e):
                    if j != i:
                        obs[b, i, col] = state[b, j, 0] - ox
                        obs[b, i, col + 1] = state[b, j, 1] - oy
                        col += 2
            n_contacts = 0  # integer counters: no float dependency chain through the loop
            new_contacts = 0
            connected = False
            for j in range(e):
                sx, sy = state[b, j, 0], state[b, j, 1]
                dx = sx - px
                dy = sy - py
                d = math.sqrt(dx * dx + dy * dy)
                is_edge = (d > 0.0) & (d < rho)
                if graph:
                    feat[b, i, j, 0] = sx - ox
                    feat[b, i, j, 1] = sy - oy
                    feat[b, i, j, 2] = state[b, j, 2] - ovx
                    feat[b, i, j, 3] = state[b, j, 3] - ovy
                    tx = goals[b, j, 0] if j < n else sx
                    ty = goals[b, j, 1] if j < n else sy
                    feat[b, i, j, 4] = (tx - ox) * goal_keep[i, j]
                    feat[b, i, j, 5] = (ty - oy) * goal_keep[i, j]
                    edge[b, i, j] = is_edge
                    edist[b, i, j] = d
                if score:
                    contact = d < collision_dist and collide[i, j]  # rare: a well-predicted branch
                    if contact:
                        n_contacts += 1
                        if not prev_contact[b, i, j]:
                            new_contacts += 1
                    prev_contact[b, i, j] = contact
                    connected |= is_edge
                    comm_b += is_edge & agent_agent[i, j]
            if score:
                arrived = goal_dist[b, i] < goal_radius
                new = arrived and acc[REACHED, b, i] == 0.0
                at_goal[b, i] = arrived
                first[b, i] = new
                if new:
                    acc[REACHED, b, i] += 1.0
                    acc[FIRST_ARRIVAL, b, i] += t[b]
                if not arrived:
                    acc[LAST_AWAY, b, i] = t[b]
                contacts[b, i] = n_contacts
                acc[COLL_STEPS, b, i] += n_contacts
                acc[COLL_EVENTS, b, i] += new_contacts
                acc[CONNECTED, b, i] += connected
                acc[BURNS, b, i] += action[b, i] > 0
                acc[DISTANCE, b, i] += step_len[b, i]
        if not score:
            continue
        comm[b] += comm_b
        finished = t[b] >= steps_per_episode
        done[b, 0] = finished
        n_done += finished
    return n_done


@_jit
def observe_serial(state, goals, n, noise, sigma, info_mode, goal_keep, rho, obs, feat, edge, edist,
                   score, t, acc, comm, prev_contact, collide, agent_agent, action, step_len, collision_dist,
                   goal_radius, goal_dist, at_goal, first, contacts, steps_per_episode, done):
    return _observe_worlds(0, state.shape[0], state, goals, n, noise, sigma, info_mode, goal_keep, rho, obs, feat,
                           edge, edist, score, t, acc, comm, prev_contact, collide, agent_agent, action, step_len,
                           collision_dist, goal_radius, goal_dist, at_goal, first, contacts, steps_per_episode, done)


@_compiled(parallel=True)
def observe_parallel(state, goals, n, noise, sigma, info_mode, goal_keep, rho, obs, feat, edge, edist,
                     score, t, acc, comm, prev_contact, collide, agent_agent, action, step_len, collision_dist,
                     goal_radius, goal_dist, at_goal, first, contacts, steps_per_episode, done):
    n_worlds = state.shape[0]
    chunk = (n_worlds + CHUNKS - 1) // CHUNKS
    n_done = 0
    for c in nb.prange(CHUNKS):
        n_done += _observe_worlds(c * chunk, min(n_worlds, (c + 1) * chunk), state, goals, n, noise, sigma,
                                  info_mode, goal_keep, rho, obs, feat, edge, edist, score, t, acc, comm,
                                  prev_contact, collide, agent_agent, action, step_len, collision_dist,
                                  goal_radius, goal_dist, at_goal, first, contacts, steps_per_episode, done)
    return n_done


@_jit
def place_sequentially(pool, half_width, separation2, fixed, fixed_separation2, out, placed, tries, max_tries):
    """Sequential rejection placement, resumable: point k of world w takes the next pool candidate
    that keeps its separations from points 0..k-1 and the fixed points.

    pool [W, P, 2] U(0, 1) draws, used in order as candidates in U(-half_width, half_width)^2;
    separation2 [K, K] squared minimum distances (used for j < k; 0 means none); fixed [W, F, 2]
    points every new point keeps ``fixed_separation2`` from. out [W, K, 2], placed [W] (points
    placed so far) and tries [W] (candidates rejected for the current point) are read and updated,
    so a world whose pool runs out continues with the next pool exactly where it stopped. A world
    whose current point is rejected ``max_tries`` times in a row is jammed (no room left for it)
    and starts over. Returns the number of worlds not yet complete.
    """
    n_worlds, n_cand = pool.shape[0], pool.shape[1]
    count, n_fixed = out.shape[1], fixed.shape[1]
    unfinished = 0
    for w in range(n_worlds):
        k = placed[w]
        ptr = 0
        while k < count and ptr < n_cand:
            x = (2.0 * pool[w, ptr, 0] - 1.0) * half_width
            y = (2.0 * pool[w, ptr, 1] - 1.0) * half_width
            ptr += 1
            ok = True
            for j in range(k):
                dx, dy = x - out[w, j, 0], y - out[w, j, 1]
                if dx * dx + dy * dy < separation2[k, j]:
                    ok = False
                    break
            if ok and fixed_separation2 > 0.0:
                for f in range(n_fixed):
                    dx, dy = x - fixed[w, f, 0], y - fixed[w, f, 1]
                    if dx * dx + dy * dy < fixed_separation2:
                        ok = False
                        break
            if ok:
                out[w, k, 0] = x
                out[w, k, 1] = y
                k += 1
                tries[w] = 0
            else:
                tries[w] += 1
                if tries[w] >= max_tries:  # jammed: start this world over
                    k = 0
                    tries[w] = 0
        placed[w] = k
        unfinished += k < count
    return unfinished
