"""The simulated C-arm for the closed loop: frames of the TRUE scope shape, with latency and faults.

Frames are exposed at ``fps`` (on the first control tick at or after each exposure time),
rendered by :class:`~ctendo_cli.phantom.xray.XraySimulator` from the plant's true
centreline in the true bench geometry, and arrive ``latency_s`` later. Faults (each drawn
per frame from the seed):

- **dropout** (``dropout_rate``): a dense occluder covers the tip
  (``Occlusion.hiding_tip``), so the detector finds no tip or a wrong one;
- **outlier** (``outlier_rate``): the frame shows the scope displaced by 5-15 mm in the
  image plane (a motion artefact or a frame from the wrong moment); the detector reports
  it faithfully, so the measurement is an outlier the supervisor must gate;
- **frozen** (``frozen_rate``): the grabber repeats the previous image with a new timestamp;
- **latency spike** (``latency_spike_rate``, ``latency_spike_ms``): the frame arrives that
  much later.

The imaging chain is fixed for a run (``randomize=False``: one contrast, blur and dose);
quantum noise is drawn per frame.
"""

from __future__ import annotations

import heapq

import numpy as np

from ctendo_cli.devices import ImageFrame


class SimImager:
    """Implements :class:`~ctendo_cli.devices.Imager` over a simulated plant.

    Parameters
    ----------
    xray
        An ``XraySimulator`` of the phantom in the true set-up.
    true_centerline
        ``() -> (n, 3)`` true centreline in the base frame now (``SimPlant.true_centerline``).
    radius_mm
        Scope radius.
    seed
        Seeds noise and fault draws.
    """

    def __init__(self, xray, true_centerline, *, radius_mm: float, seed: int, fps: float = 15.0,
                 latency_s: float = 0.1, dropout_rate: float = 0.0, outlier_rate: float = 0.0,
                 frozen_rate: float = 0.0, latency_spike_ms: float = 0.0,
                 latency_spike_rate: float = 0.1, occlusion_factory=None):
        self.xray = xray
        self.true_centerline = true_centerline
        self.radius_mm = float(radius_mm)
        self.rng = np.random.default_rng(seed)
        self.fault_rng = np.random.default_rng([seed, 7])
        self.period_s = 1.0 / float(fps)
        self.latency_s = float(latency_s)
        self.rates = {"dropout": dropout_rate, "outlier": outlier_rate, "frozen": frozen_rate}
        self.spike_s = float(latency_spike_ms) / 1000.0
        self.spike_rate = float(latency_spike_rate) if latency_spike_ms > 0 else 0.0
        self._occlusion_factory = occlusion_factory
        self._next_t = 0.0
        self._index = 0
        self._queue: list[tuple[float, int, ImageFrame]] = []
        self._last_image: np.ndarray | None = None
        self.faults = {"dropout": 0, "outlier": 0, "frozen": 0, "latency_spike": 0}
        self.render_times_s: list[float] = []

    def _hiding(self, tip_uv: np.ndarray):
        if self._occlusion_factory is not None:
            return self._occlusion_factory(tip_uv)
        from ctendo_cli.phantom.xray import Occlusion

        return Occlusion.hiding_tip(tip_uv)

    def _expose(self, t_s: float) -> ImageFrame:
        import time

        r = self.fault_rng.random(3)
        fault = ""
        centerline = self.true_centerline()
        t0 = time.perf_counter()
        if r[2] < self.rates["frozen"] and self._last_image is not None:
            fault = "frozen"
            image = self._last_image
            tip_uv = np.full(2, np.nan)
        else:
            occlusion = None
            if r[0] < self.rates["dropout"]:
                fault = "dropout"
                tip_uv, _ = self.xray.project_base(centerline[-1:])
                occlusion = self._hiding(tip_uv[0])
            elif r[1] < self.rates["outlier"]:
                fault = "outlier"
                ang = self.fault_rng.uniform(0, 2 * np.pi)
                shift_mm = self.fault_rng.uniform(5.0, 15.0)
                carm_from_base = np.linalg.inv(self.xray.setup.base_from_carm)
                shift = np.eye(4)  # in the C-arm frame: x, y span the image plane
                shift[:2, 3] = shift_mm * np.array([np.cos(ang), np.sin(ang)])
                fr = self.xray.render(centerline, self.radius_mm, self.rng, occlusion=None,
                                      carm_from_base=shift @ carm_from_base, randomize=False)
                image, tip_uv = fr.image, fr.tip_uv
            if fault != "outlier":
                fr = self.xray.render(centerline, self.radius_mm, self.rng, occlusion=occlusion,
                                      randomize=False)
                image, tip_uv = fr.image, fr.tip_uv
        self.render_times_s.append(time.perf_counter() - t0)
        if fault:
            self.faults[fault] += 1
        self._last_image = image
        latency = self.latency_s
        if self.spike_rate > 0 and self.fault_rng.random() < self.spike_rate:
            latency += self.spike_s
            self.faults["latency_spike"] += 1
        frame = ImageFrame(image, t_s, t_s + latency, self._index,
                           {"tip_uv": np.asarray(tip_uv, dtype=float), "fault": fault})
        self._index += 1
        return frame

    def poll(self, t_s: float) -> list[ImageFrame]:
        """Expose any frame due by ``t_s``; return the frames that have arrived (oldest arrival first)."""
        while self._next_t <= t_s + 1e-12:
            frame = self._expose(t_s)
            heapq.heappush(self._queue, (frame.t_arrival_s, frame.index, frame))
            self._next_t += self.period_s
        out = []
        while self._queue and self._queue[0][0] <= t_s + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        return out
