"""MuJoCo standing in for a rig: the project's :class:`~accfb_mujoco.simulation.plant.Plant` on the far
side of the datagram protocol (:mod:`~accfb_mujoco.numerics.udp_protocol`).

At each control instant t_k = k h the rig reads its accelerometers (``mj_forward`` with the force
of reply k - 1 still held, as the project's loop reads them), sends sample k, and holds over the
next period the force of the reply to sample k if it came in time, else the force it held before:

* **lock-step**: it waits for the reply to sample k (up to ``timeout`` s) before stepping: as fast
  as the controller answers, and deterministic; the run is then the offline closed loop's, sample
  for sample. A refusal (nothing listens at the controller's address: not started, or stopped) ends
  the wait at once, as no reply can come: a rig whose controller died finishes its run at its own
  pace instead of waiting out the timeout at every sample;
* **paced**: it sends sample k at the wall-clock time start + t_k and takes the last reply to
  sample k that arrives before t_{k+1}; a later reply is counted late and ignored. A rig more
  than a period behind its schedule slips it (an overrun) rather than send a burst.

With ``drop_rate`` the rig skips sending a sample with that probability (seeded): the controller
sees a gap in the sequence numbers, a dropped sample for its estimator. With ``noise_std`` its
accelerometers are noisy: white Gaussian noise of that sigma is added to every sample it sends,
drawn from the seed's streams as the offline loop draws it (so a lock-step run is the offline
noisy run, sample for sample).

It keeps the truth (:class:`RigRun`): the state, the true acceleration, its integral and the force
held, which accfb-rig (:mod:`accfb_mujoco.recording.udp`) records for the viewer.

Run:  accfb-control --listen 127.0.0.1:5005 --out recordings/udp_control.rrd &
      accfb-rig --connect 127.0.0.1:5005 --lockstep --out recordings/udp_rig.rrd
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..numerics.noise import GaussianNoise, SampleDropper
from ..numerics.udp_protocol import pack_sample, unpack_reply
from .plant import Plant


@dataclass
class RigRun:
    """The truth of a rig's run of K + 1 instants (c carts, p accelerometers), SI units.

    ``t`` (K+1,) s; ``q``, ``qdot``, ``q_int`` (K+1, c) in m, m/s, m*s; ``y`` (K+1, p) the true
    accelerations in m/s^2 (what was sent, before any bias); ``sent`` (K+1,) whether sample k was
    sent; ``u`` (K+1,) the force in N held from t_k on (the last instant's: the one it would hold
    next); ``answered`` (K+1,) whether the reply to sample k came in time; ``send_late`` (K+1,) how
    long after its instant (start + t_k on the wall clock) sample k left, in s (0 in lock-step: no
    schedule); ``round_trip`` (K+1,) from sending sample k to its reply, in s (NaN: none in time). ``counts``: replies
    ``late`` (after their deadline), ``unanswered`` (no reply in time), ``foreign`` (a reply to no
    sample the rig is waiting for, or not a reply), ``refused`` (the controller's port refused a
    sample: nothing listens there), ``overruns`` (paced: a sample sent more than a period
    after its instant; the wall-clock schedule then slips by as much, instead of sending a burst to
    catch up).
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    q_int: np.ndarray
    y: np.ndarray
    sent: np.ndarray
    u: np.ndarray
    answered: np.ndarray
    send_late: np.ndarray
    round_trip: np.ndarray
    joints: tuple[str, ...]
    sensors: tuple[str, ...]
    lockstep: bool
    counts: dict[str, int] = field(default_factory=dict)
    config: dict = field(default_factory=dict)


def run_rig(
    plant: Plant,
    duration: float,
    nstep: int,
    sock: socket.socket,
    lockstep: bool = True,
    timeout: float = 1.0,
    drop_rate: float = 0.0,
    seed: int = 0,
    accel_bias: float = 0.0,
    noise_std: float = 0.0,
    clock: Callable[[], float] = time.monotonic,
    progress: Callable[[float], None] | None = None,
    observe: Callable[[int, RigRun], None] | None = None,
) -> RigRun:
    """Run the rig for ``duration`` s at ``nstep`` physics steps per control period over the connected
    UDP socket ``sock``; return its :class:`RigRun`.

    ``timeout`` in s: how long lock-step waits for a reply before it holds the previous force.
    ``accel_bias`` in m/s^2 is added to every sample sent (a miscalibrated accelerometer), then
    white Gaussian noise of standard deviation ``noise_std`` in m/s^2, drawn at every instant (sent or
    not) from ``seed``'s streams, one per accelerometer, as the offline loop draws it.
    ``observe(k, run)`` is called once instant k is done (its force held and stepped): ``run``'s
    arrays are the run's own, filled up to row k (the live stream:
    :class:`~accfb_mujoco.simulation.udp_live.RigViews`).
    """
    if plant.n_runs != 1:
        raise ValueError("a rig is one plant: load it with n_runs = 1")
    h = nstep * plant.params.timestep
    K = int(round(duration / h))
    if K < 1 or abs(K * h - duration) > 1e-9 * duration:
        raise ValueError(f"the duration {duration:g} s is not a whole number of control periods of {h:g} s")
    if not (np.isfinite(timeout) and timeout > 0):
        raise ValueError(f"the reply timeout must be a finite time > 0 s, got {timeout}")
    c, p = plant.n_carts, plant.system.p
    scalar = plant.scalar
    t = np.arange(K + 1) * h  # the offline loop's instants, bit for bit
    times = t.tolist()
    q, qdot, q_int = np.zeros((K + 1, c)), np.zeros((K + 1, c)), np.zeros((K + 1, c))
    y_true = np.zeros((K + 1, p))
    sent = np.ones(K + 1, dtype=bool)
    forces = np.zeros(K + 1)
    answered = np.zeros(K + 1, dtype=bool)
    send_late, round_trip = np.zeros(K + 1), np.full(K + 1, np.nan)
    counts = {"late": 0, "unanswered": 0, "foreign": 0, "refused": 0, "overruns": 0}
    dropper = SampleDropper(drop_rate, [seed]) if drop_rate > 0 else None
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"the noise's standard deviation must be a finite value >= 0 m/s^2, got {noise_std}")
    noises = [GaussianNoise(noise_std, [seed], stream=j) for j in range(p)] if noise_std > 0 else []
    buffer = bytearray(64)  # a reply is 12 bytes: anything longer is foreign
    p_ = plant.params
    run = RigRun(
        t=t,
        q=q,
        qdot=qdot,
        q_int=q_int,
        y=y_true,
        sent=sent,
        u=forces,
        answered=answered,
        send_late=send_late,
        round_trip=round_trip,
        joints=p_.joint_names,
        sensors=p_.sensor_names,
        lockstep=lockstep,
        counts=counts,
    )
    plant.reset()
    u_held = 0.0
    start = clock()
    every = max(1, K // 100)
    for k, t_k in enumerate(times):
        if scalar:
            y, x, xdot = plant.read()
            q[k, 0], qdot[k, 0], y_true[k, 0] = x, xdot, y
            sample = (y + accel_bias,)
            if noises:
                sample = (sample[0] + float(noises[0].draw()[0]),)
        else:
            ys, state = plant.sense()
            q[k], qdot[k], y_true[k] = state[0, :c], state[0, c:], ys[0]
            sent_y = ys[0] + accel_bias
            if noises:
                sent_y = sent_y + np.array([g.draw()[0] for g in noises])
            sample = tuple(sent_y.tolist())
        if k > 0:  # the true integral, as the loops compute it (trapezoid with end corrections)
            q_int[k] = q_int[k - 1] + 0.5 * h * (q[k - 1] + q[k]) + h * h / 12 * (qdot[k - 1] - qdot[k])
        if dropper is not None and k > 0 and bool(dropper.draw()[0]):
            sent[k] = False
        if not lockstep:
            _wait_until(sock, start + t_k, clock, buffer, counts)  # late replies to earlier samples
        if sent[k]:
            sent_at = clock()
            sock.send(pack_sample(k, t_k, sample))
            if not lockstep:
                send_late[k] = sent_at - (start + t_k)
                if send_late[k] > h:  # a whole period behind: the schedule slips rather than bursts to catch up
                    start += send_late[k]
                    counts["overruns"] += 1
        if k == K:
            forces[k] = u_held
            if observe is not None:
                observe(k, run)
            break
        if sent[k]:
            reply = _reply(sock, k, buffer, counts, timeout if lockstep else None, start + times[k + 1], clock)
            if reply is not None:
                (u_held, arrived), answered[k] = reply, True
                round_trip[k] = arrived - sent_at
            else:
                counts["unanswered"] += 1
        forces[k] = u_held
        plant.step(u_held if scalar else np.array([u_held]), nstep)
        if observe is not None:
            observe(k, run)
        if progress is not None and (k % every == 0):
            progress(k / K)
    if progress is not None:
        progress(1.0)
    run.config = {
        "model": plant.path,
        "control_period_s": h,
        "duration_s": duration,
        "lockstep": lockstep,
        "reply_timeout_s": timeout,
        "drop_rate": drop_rate,
        "seed": seed,
        "accel_bias": accel_bias,
        "noise_std": noise_std,
        "samples_sent": int(sent.sum()),
        "replies": dict(counts),
        "joints": list(p_.joint_names),
        "sensors": list(p_.sensor_names),
        "geometry": plant.layout,
        "plant": p_.as_dict(),
    }
    return run


def _reply(sock, k: int, buffer: bytearray, counts: dict, timeout: float | None, deadline: float, clock):
    """(force, arrival time) of the reply to sample ``k``: waiting up to ``timeout`` s (lock-step) or until
    the wall clock reads ``deadline`` (paced; the last such reply wins); None if none came."""
    force = None
    end = clock() + timeout if timeout is not None else deadline
    while True:
        left = end - clock()
        if left <= 0 or not select.select([sock], [], [], left)[0]:
            return force
        got = _take(sock, buffer, counts)
        if got is REFUSED and timeout is not None:  # lock-step: nothing listens, no reply to k can come
            return force
        if got is None or got is REFUSED:
            continue
        sequence, value = got
        if sequence == k:
            if timeout is not None:
                return value, clock()  # lock-step: the first reply to k
            force = value, clock()
        else:
            counts["late"] += 1


def _wait_until(sock, when: float, clock, buffer: bytearray, counts: dict) -> None:
    """Paced: wait for the wall clock to read ``when``, counting the replies that arrive meanwhile as late."""
    while True:
        left = when - clock()
        if left <= 0:
            return
        if select.select([sock], [], [], left)[0] and _take(sock, buffer, counts) not in (None, REFUSED):
            counts["late"] += 1


REFUSED = "refused"  # _take's word for an ICMP refusal: nothing listens at the controller's address (now)


def _take(sock, buffer: bytearray, counts: dict):
    """One datagram as a reply (sequence, force), None (counted foreign), or :data:`REFUSED` (counted:
    nothing listens, as a controller that stopped; lock-step then does not wait out its timeout)."""
    try:
        n = sock.recv_into(buffer)
    except ConnectionRefusedError:  # no controller listens (yet): an ICMP error on the connected socket
        counts["refused"] += 1
        return REFUSED
    got = unpack_reply(bytes(buffer[:n]))
    if got is None or not np.isfinite(got[1]):
        counts["foreign"] += 1
        return None
    return got
