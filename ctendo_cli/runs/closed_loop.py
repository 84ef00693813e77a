"""The wiring of one closed-loop run (the application layer: above the stages and the
simulators, below the CLI). ``ctendo run-control``, the sweep's cases, the benchmarks and the
tests all run a session through :func:`run_session`; the CLI only parses options and writes
the files.
"""

from __future__ import annotations

from ctendo_cli.config import OptionValueError
from ctendo_cli.errors import CtendoError


def run_session(inputs, cfg, *, plant: str = "sim", feedback: str = "image", seed: int = 0,
                ct=None, xray=None, detect_method: str | None = None, detect=None, progress=None,
                setup=None, robot_urdf=None) -> tuple[dict, dict, dict]:
    """Wire one run: controller pieces, plant (sim or tcp) and imager, loop, summary.

    Returns the run.npz arrays, their meta and the run.json payload (without the config).
    """
    import numpy as np

    from ctendo_cli.control.loop import run_loop
    from ctendo_cli.control.session import prepare_run, summarise_run
    from ctendo_cli.kinematics.system import Compensation, load_system
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.phantom.sim_plant import build_sim_bench

    setup = setup if setup is not None else default_setup()
    model = load_system(compensation=inputs.compensation, robot_urdf=robot_urdf)
    prep = prepare_run(waypoints_plane=inputs.waypoints_plane,
                       ct_from_phantom=inputs.ct_from_phantom, sdf=inputs.sdf,
                       base_from_phantom_est=inputs.base_from_phantom_est, model=model,
                       d_o_mm=inputs.d_o_mm, config=cfg, feedback=feedback,
                       image_map=inputs.image_map, calibrated=inputs.calibrated,
                       q_init=setup.q_measure, detect=detect, detect_method=detect_method)
    start_dir_phantom = (np.linalg.inv(inputs.base_from_phantom_est)[:3, :3]
                         @ prep.info["start_direction_base"])
    true_system = load_system(compensation=Compensation.paper(), robot_urdf=robot_urdf)
    if plant == "sim":
        the_plant, imager = build_sim_bench(
            setup=setup, waypoints_plane=inputs.waypoints_plane,
            ct_from_phantom=inputs.ct_from_phantom, sdf=inputs.sdf, config=cfg,
            feedback=feedback, seed=seed, start_direction_phantom=start_dir_phantom,
            s_from_tip_mm=prep.s_from_tip_mm, ct=ct, xray=xray, true_system=true_system)
        faults = lambda: {**(imager.faults if imager is not None else {}),  # noqa: E731
                          **({"stuck_joint": 1} if cfg.sim.stuck_joint is not None else {})}
        renders = lambda: imager.render_times_s if imager is not None else []  # noqa: E731
    else:
        from ctendo_cli.control.tcp_plant import TcpPlant

        if feedback == "image":
            raise OptionValueError("--feedback: --plant tcp runs with --feedback kinematic (no "
                                   "C-arm link is implemented)")
        from ctendo_cli.control.tcp_plant import LinkError

        the_plant, imager = TcpPlant(cfg.tcp.host, cfg.tcp.port, n_joints=model.n,
                                     timeout_s=cfg.tcp.timeout_s, q_min=model.q_min,
                                     q_max=model.q_max), None
        try:
            the_plant.connect()
        except LinkError as exc:
            raise CtendoError(f"robot link: {exc}") from None
        faults = lambda: {}  # noqa: E731
        renders = lambda: []  # noqa: E731
    result = run_loop(the_plant, imager, prep.controller, prep.supervisor, prep.tracker,
                      prep.perception, q0=prep.q0, dt_s=prep.controller.dt_s, max_time_s=cfg.max_time_s,
                      realtime=(plant == "tcp"), progress=progress)
    arrays, meta, summary = summarise_run(
        prep, result, base_from_phantom_true=setup.base_from_phantom,
        waypoints_plane=inputs.waypoints_plane, q_min=model.q_min, q_max=model.q_max,
        qd_max=model.qd_max, d_o_mm=inputs.d_o_mm, faults_injected=faults(), plant=plant,
        render_times_s=renders())
    summary["registration_predicted_tre_mm"] = inputs.registration_tre_mm
    summary["robot_model"] = model.arm.model_id
    if plant == "tcp":
        summary["link"] = {"address": the_plant.address, "failure": the_plant.failed or None,
                           "stop_sent": the_plant.stop_sent}
    return arrays, meta, summary
