"""The closed loop: plant state -> perception -> supervisor -> waypoint tracking -> QP -> command.

Each control tick of ``dt_s`` (plant time):

1. the plant applies the previous command for ``dt_s`` and reports the measured joints;
2. frames that arrived from the imager are detected, mapped to the plane and fused by the
   supervisor (gated; dropouts, frozen and stale frames dropped);
3. joints that stopped following their commands are locked;
4. the tip estimate (model + image offset) gives the desired tip velocity toward the
   current waypoint, scaled by what the supervisor allows;
5. the QP gives the joint velocities; a failed solve sends zero (hold).

The loop ends when the target is reached, the supervisor gives up, the plant stops itself
(watchdog), or ``max_time_s`` passes. With ``realtime=True`` (hardware) each tick waits for
its slot on the wall clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from ctendo_cli.control.controller import QpController
from ctendo_cli.control.perception import TipPerception
from ctendo_cli.devices import Imager, Plant
from ctendo_cli.control.status import Status
from ctendo_cli.control.supervisor import Supervisor
from ctendo_cli.control.tracking import WaypointTracker

_STOPS = (Status.STOPPED_WATCHDOG, Status.STOPPED_NO_MEASUREMENT, Status.STOPPED_SOLVER,
          Status.STOPPED_TIMEOUT)


@dataclass
class RunLog:
    """Per-tick arrays of one run (see the ``ctendo.run`` schema); ``arrays()`` stacks them."""

    t_s: list = field(default_factory=list)
    q: list = field(default_factory=list)
    q_dot: list = field(default_factory=list)
    q_true: list = field(default_factory=list)
    tip_true_base: list = field(default_factory=list)
    tip_estimate_base: list = field(default_factory=list)
    tip_measured_base: list = field(default_factory=list)
    target_base: list = field(default_factory=list)
    min_clearance_mm: list = field(default_factory=list)
    model_clearance_mm: list = field(default_factory=list)
    solve_time_s: list = field(default_factory=list)
    tick_time_s: list = field(default_factory=list)
    status: list = field(default_factory=list)
    waypoint_index: list = field(default_factory=list)
    image_acquired_s: list = field(default_factory=list)
    image_time_s: list = field(default_factory=list)
    slack_mm_s: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, v in self.__dict__.items():
            a = np.asarray(v, dtype=float)
            out[k] = a
        out["status"] = np.asarray(self.status, dtype=np.int8)
        out["waypoint_index"] = np.asarray(self.waypoint_index, dtype=np.int32)
        return out


@dataclass
class LoopResult:
    """Outcome of :func:`run_loop`."""

    log: RunLog
    final_status: Status
    reached: bool
    time_to_target_s: float | None
    ticks: int
    wall_time_s: float
    events: dict[str, int]
    message: str = ""


def run_loop(plant: Plant, imager: Imager | None, controller: QpController,
             supervisor: Supervisor, tracker: WaypointTracker,
             perception: TipPerception | None, *, q0: np.ndarray, dt_s: float,
             max_time_s: float, realtime: bool = False,
             progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
             body_offset: str = "blend") -> LoopResult:
    """Run the closed loop from ``q0`` until the target, a stop, or ``max_time_s``.

    Parameters
    ----------
    plant, imager
        The robot and the image source (``imager=None``: no images, e.g. kinematic feedback).
    controller, supervisor, tracker, perception
        The pieces built for this run.
    q0 : (11,) rad
        Start configuration.
    dt_s, max_time_s
        Control tick and time limit (plant time, s).
    realtime
        Pace ticks on the wall clock (hardware plants).
    progress
        Wraps the tick iterator (a progress bar); receives ``range(n_ticks)``.
    body_offset
        How the image offset shifts the model's body points before the distance query:
        ``"blend"`` (the offset measured while straight for the shaft, blended to the
        current one at the tip: see :meth:`QpController.tick`), ``"full"`` (the current
        offset for every point), ``"none"``.
    """
    log = RunLog()
    events: dict[str, int] = {}
    wall0 = time.perf_counter()
    state = plant.start(np.asarray(q0, dtype=float))
    q_dot = np.zeros(controller.n)
    n_ticks = int(np.ceil(max_time_s / dt_s))
    ticks: Iterable[int] = range(n_ticks)
    if progress is not None:
        ticks = progress(ticks)
    final = Status.STOPPED_TIMEOUT
    reached = False
    t_reached = None
    message = ""
    k = -1
    for k in ticks:
        if k > 0:
            state = plant.step(q_dot, dt_s)
            if realtime:
                wait = wall0 + k * dt_s - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
        t = float(state.t_s)
        if not state.ok:
            final, message = Status.STOPPED_WATCHDOG, state.message
            _record(log, state, np.zeros(controller.n), np.full(3, np.nan), np.full(3, np.nan),
                    tracker, final, (np.nan, np.nan), np.nan, 0.0, 0.0, np.nan)
            break
        q = np.asarray(state.q, dtype=float)
        supervisor.record_joints(t, q)
        event: Status | None = None
        tip_meas = np.full(3, np.nan)
        image_t = np.nan
        det_t = np.nan
        if imager is not None:
            for frame in imager.poll(t):
                image_t = frame.t_acquired_s
                if perception is None:
                    continue
                prior = supervisor.tip_estimate(supervisor.history.at(frame.t_acquired_s))
                prior_xy = (supervisor.phantom_from_base[:3, :3] @ prior
                            + supervisor.phantom_from_base[:3, 3])[:2]
                m = perception.measure(frame, prior_plane_xy=prior_xy)
                det_t = m.time_s if not np.isfinite(det_t) else det_t + m.time_s
                ev, p_meas = supervisor.on_measurement(m, t)
                if p_meas is not None and ev is None:  # fused (not gated, not initialising)
                    tip_meas = p_meas
                if ev is not None:
                    event = ev
                    events[ev.name.lower()] = events.get(ev.name.lower(), 0) + 1
        new_stuck = supervisor.check_stuck(t, q)
        if np.any(new_stuck):
            controller.locked |= new_stuck
            event = Status.JOINT_STUCK
            events["joint_stuck"] = events.get("joint_stuck", 0) + 1
        p_est = supervisor.tip_estimate(q)
        scale, steady = supervisor.speed(t)
        status = steady if event is None else event
        if steady in _STOPS:
            final = steady
            _record(log, state, np.zeros(controller.n), p_est, tip_meas, tracker, final,
                    (image_t, det_t), np.nan, 0.0, 0.0, np.nan)
            break
        v_des = tracker.update(p_est, t, speed_scale=scale)
        if tracker.reached:
            reached, t_reached, final = True, t, Status.REACHED
            _record(log, state, np.zeros(controller.n), p_est, tip_meas, tracker, final,
                    (image_t, det_t), np.nan, 0.0, 0.0, np.nan)
            break
        offset = {"full": supervisor.bias_base, "blend": supervisor.body_offsets(),
                  "none": None}[body_offset]
        if scale <= 0.0:
            q_dot = np.zeros(controller.n)
            solve_t = tick_t = 0.0
            model_clear = np.nan
            slack = np.nan
        else:
            res = controller.tick(q, v_des, speed_scale=scale, body_offset_base=offset)
            q_dot = res.q_dot
            solve_t, tick_t = res.solve_time_s, res.tick_time_s
            model_clear = res.min_clearance_mm
            slack = res.slack_norm_mm_s
            ev = supervisor.on_solve(res.ok)
            if ev is not None:
                events[ev.name.lower()] = events.get(ev.name.lower(), 0) + 1
                status = ev
                if ev in _STOPS:
                    final = ev
                    _record(log, state, q_dot, p_est, tip_meas, tracker, final, (image_t, det_t),
                            model_clear, solve_t, tick_t, slack)
                    break
        _record(log, state, q_dot, p_est, tip_meas, tracker, status, (image_t, det_t), model_clear,
                solve_t, tick_t, slack)
        supervisor.record_command(t, q_dot, dt_s)
    plant.stop()
    if final == Status.STOPPED_TIMEOUT and log.status:
        log.status[-1] = int(Status.STOPPED_TIMEOUT)
    return LoopResult(log, final, reached, t_reached, k + 1, time.perf_counter() - wall0, events,
                      message)


def _record(log: RunLog, state, q_dot, p_est, tip_meas, tracker: WaypointTracker, status: Status,
            image_t, model_clear, solve_t, tick_t, slack) -> None:
    truth = state.truth or {}
    log.t_s.append(state.t_s)
    log.q.append(np.asarray(state.q, dtype=float))
    log.q_dot.append(np.asarray(q_dot, dtype=float))
    log.q_true.append(np.asarray(truth.get("q_true", np.full(len(state.q), np.nan)), dtype=float))
    log.tip_true_base.append(np.asarray(truth.get("tip_base", np.full(3, np.nan)), dtype=float))
    log.tip_estimate_base.append(np.asarray(p_est, dtype=float))
    log.tip_measured_base.append(np.asarray(tip_meas, dtype=float))
    log.target_base.append(tracker.target.copy())
    true_clear = truth.get("min_clearance_mm", np.nan)
    log.min_clearance_mm.append(float(true_clear) if np.isfinite(true_clear) else float(model_clear))
    log.model_clearance_mm.append(float(model_clear))
    log.solve_time_s.append(float(solve_t))
    log.tick_time_s.append(float(tick_t))
    log.status.append(int(status))
    log.waypoint_index.append(int(tracker.index))
    log.image_acquired_s.append(float(image_t[0]))
    log.image_time_s.append(float(image_t[1]))
    log.slack_mm_s.append(float(slack))
