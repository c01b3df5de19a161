"""The solver bench: the NMPC backends timed on one repetition of the winding task, in one process.

Not the tuner benchmark of :mod:`agents.benchmark`: this measures the controller. It runs, on the
same reference and in one process (so that timings compare as ratios within one run on a shared
machine):

* three backends: IPOPT (the paper's reference) with its NLP functions evaluated in CasADi's
  virtual machine (``ipopt``) and compiled to C (``ipopt_compiled``: the honest baseline, the
  headline speed-up is against it), and the default fast backend, at four weight settings
  (:data:`SETTINGS`): identity, good (Q=100, R=0.01), aggressive-stable (Q=200, R=0.01: past the
  servo's stability margin but not chaotic) and aggressive (Q=1e3, R=1e-2: chaotic closed loop);
* where IPOPT's solve time goes (good setting, both IPOPT backends): CasADi's NLP functions
  (objective, constraints, gradient, Jacobian, Lagrangian Hessian; IPOPT's own timers) against
  the rest (IPOPT's linear algebra and iterations, CasADi's call overhead);
* IPOPT against itself with a 100x tighter tolerance at the aggressive setting, which measures
  how much the chaotic closed loop amplifies solver round-off (the floor of any agreement claim);
* a profile of the default backend's repetition (:func:`profile_repetition`: plant, NMPC solve,
  NMPC parameters, the loop's own work, and the env's work outside the loop);
* scale-out (:func:`agents.readings.scaling.measure_scaling`): a mix of benchmark episodes
  with 1 and 2 workers on the local process pool and on a local dask cluster, in alternating
  rounds; the per-task overhead of each executor; and from those measured figures a projection of
  a 1000-episode benchmark on 1, 2, 8 and 32 workers (Amdahl's law), labelled as a projection.

On ``env_id="TetraWinding-v1"`` every backend solves the pose-aware problem (the pose weights held at
the env's initial ones at every setting), and with ``compare_env`` (e.g. ``TetraWinding-v0``) the default
backend's repetition is also timed on that env, interleaved with the others, at every setting: the
per-repetition cost of one env against the other, measured in the same run (``repetition_cost_ratio``).

Everything goes through ``gym.make`` and the env's documented helpers (``last_log``,
``timing_hook``, ``last_solver_stats``, ``config``); nothing of the env is patched.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import resource
import time
from collections.abc import Callable
from typing import Any

import casadi
import gymnasium as gym
import numpy as np

from agents.readings.scaling import markdown as scaling_markdown
from agents.readings.scaling import measure_scaling
from winding_env import DEFAULT_ENV_ID  # importing the package registers the ids

SETTINGS: dict[str, tuple[float, float]] = {
    "identity": (1.0, 1.0),
    "good": (100.0, 0.01),
    "aggressive_stable": (200.0, 0.01),
    "aggressive": (1e3, 1e-2),
}
AGREEMENT_SETTINGS = ("identity", "good", "aggressive_stable")
#: Label of the compiled IPOPT backend in the results (``solver="ipopt", ipopt_compiled=True``).
IPOPT_COMPILED = "ipopt_compiled"
COMPARED = ("rmse_mm", "max_error_mm", "rms_du")
KPI_KEYS = ("rmse_mm", "max_error_mm", "rms_du", "sat_ratio", "solver_failures")
#: The parts of a profile (:func:`profile_repetition`), in the order they are printed.
PROFILE_PARTS = ("plant", "nmpc_solve", "nmpc_parameters", "loop", "outside_loop")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else ``platform.processor()``)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _weights(q: float, r: float) -> dict[str, np.ndarray]:
    return {"Q": np.full(3, q), "R": np.full(6, r)}


def time_repetition(env: Any, q: float, r: float) -> dict[str, Any]:
    """One repetition (``reset``) at ``Q = q I``, ``R = r I``: solve times, wall time, real-time factor, KPIs."""
    start = time.perf_counter()
    _, info = env.reset(options=_weights(q, r))
    wall = time.perf_counter() - start
    solve_ms = 1e3 * env.unwrapped.last_log.solve_time_s  # wall-clock figures are kept out of info
    traj = info["trajectory"]
    sim_time = float(traj["t"][-1] - traj["t"][0])
    return {
        "solve_ms_median": float(np.median(solve_ms)),
        "solve_ms_p99": float(np.percentile(solve_ms, 99)),
        "solve_ms_max": float(np.max(solve_ms)),
        "repetition_s": wall,
        "rtf": sim_time / wall,
        "n_steps": int(solve_ms.size),
        "kpi": {k: info["kpi"][k] for k in KPI_KEYS},
    }


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def profile_repetition(env: Any, q: float, r: float) -> dict[str, Any]:
    """Where one repetition's wall time goes, through the env's timing hook.

    Returns:
        ``repetition_s`` (the whole ``reset``), ``steps``, ``seconds`` of each of :data:`PROFILE_PARTS`
        (the control loop's plant, NMPC solve, NMPC parameters (M, h, warm start) and its own work,
        and the env's work outside the loop: resets, KPIs, info), which sum to ``repetition_s``.
    """
    with env.unwrapped.timing_hook() as profile:
        start = time.perf_counter()
        env.reset(options=_weights(q, r))
        total = time.perf_counter() - start
    seconds = {**profile.split(), "outside_loop": total - profile.total_s}
    return {"repetition_s": total, "steps": profile.steps, "seconds": seconds}


def profile_fractions(profile: dict[str, Any]) -> dict[str, float]:
    """A profile as fractions of the repetition: ``nmpc`` (the solve), ``nmpc_glue`` (its parameters),
    ``plant`` and ``glue`` (the loop's own work and the env's outside it)."""
    s, total = profile["seconds"], profile["repetition_s"]
    return {"repetition_s": total, "nmpc": s["nmpc_solve"] / total, "nmpc_glue": s["nmpc_parameters"] / total,
            "plant": s["plant"] / total, "glue": (s["loop"] + s["outside_loop"]) / total}


def ipopt_split(env: Any, q: float, r: float) -> dict[str, float]:
    """Mean per solve: solve time, time in the NLP functions (IPOPT's stats), IPOPT iterations."""
    nlp_s: list[float] = []
    iterations: list[int] = []

    def after_step(_: Any) -> None:
        stats = env.unwrapped.last_solver_stats
        nlp_s.append(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))
        iterations.append(int(stats.get("iter_count", 0)))

    with env.unwrapped.timing_hook(after_step):
        env.reset(options=_weights(q, r))
    solve_ms = 1e3 * float(np.mean(env.unwrapped.last_log.solve_time_s))
    nlp_ms = 1e3 * float(np.mean(nlp_s))
    return {"solve_ms_mean": solve_ms, "nlp_functions_ms_mean": nlp_ms, "rest_ms_mean": solve_ms - nlp_ms,
            "iterations_mean": float(np.mean(iterations))}


def machine(load_start: tuple[float, float, float]) -> dict[str, Any]:
    """The machine and the versions a timing depends on, with the load averages at the start and now."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": getattr(casadi, "__version__", "?"),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "platform": platform.platform(),
        "loadavg_start": load_start,
        "loadavg_end": os.getloadavg(),
    }


def progress_steps(rounds: int, scale_out: bool = True, compare: bool = False) -> int:
    """How many times :func:`run_solver_bench` calls its ``progress`` (``compare``: with a ``compare_env``)."""
    return 3 * len(SETTINGS) + 2 + 1 + 1 + (4 * rounds if scale_out else 0) + (len(SETTINGS) + 1 if compare else 0)


def run_solver_bench(layers: int = 4, scale_layers: int = 1, scale_episode_length: int = 20, rounds: int = 3,
                     scale_out: bool = True, progress: Callable[[], object] | None = None,
                     env_id: str = DEFAULT_ENV_ID, compare_env: str | None = None) -> dict[str, Any]:
    """Run the whole bench (module docstring); returns its JSON-ready result.

    Args:
        layers: Winding layers of the timed task.
        scale_layers: Layers of the task of the scale-out measurement's benchmark episodes.
        scale_episode_length: Steps of each of those episodes.
        rounds: Alternating rounds of the scale-out measurement.
        scale_out: Measure the scale-out (False: the backends only).
        progress: Called after each measured part (:func:`progress_steps` times in all).
        env_id: The registered env every backend runs on.
        compare_env: Another registered env whose default-backend repetition is timed beside ``env_id``'s
            (None: none).

    Raises:
        ValueError: If ``compare_env`` is ``env_id``.
    """
    if compare_env is not None and compare_env == env_id:
        raise ValueError(f"compare_env must differ from env_id, both are {env_id!r}")
    tick = progress or (lambda: None)
    load_start = os.getloadavg()
    base: Any = gym.make(env_id, layers=layers)
    default = base.unwrapped.config.controller.solver
    envs: dict[str, Any] = {"ipopt": gym.make(env_id, layers=layers, solver="ipopt"),
            IPOPT_COMPILED: gym.make(env_id, layers=layers, solver="ipopt", ipopt_compiled=True),
            default: base}
    backends = list(envs)
    other: Any = None if compare_env is None else gym.make(compare_env, layers=layers)
    per_setting: dict[str, dict[str, Any]] = {name: {} for name in SETTINGS}
    on_other: dict[str, dict[str, Any]] = {}
    try:
        if other is not None:  # both envs of the ratio once untimed: first-call costs stay out of it
            time_repetition(base, *SETTINGS["good"]), time_repetition(other, *SETTINGS["good"])
            tick()
        for name, (q, r) in SETTINGS.items():
            for b in backends:  # interleaved, so that load changes hit every backend alike
                per_setting[name][b] = time_repetition(envs[b], q, r)
                tick()
            if other is not None:
                on_other[name] = time_repetition(other, q, r)
                tick()
        split = {b: ipopt_split(envs[b], *SETTINGS["good"]) for b in ("ipopt", IPOPT_COMPILED)}
        tick(), tick()
        # The chaos floor: IPOPT against IPOPT with a 100x tighter tolerance (its own env, in place of the first).
        # Its config holds every keyword of env_id's version: built through the id that adds none.
        config = envs["ipopt"].unwrapped.config
        envs.pop("ipopt").close()
        envs["ipopt_tol1e-10"] = gym.make(DEFAULT_ENV_ID, config=dataclasses.replace(
            config, controller=dataclasses.replace(config.controller, tol=1e-10)))
        chaos = time_repetition(envs["ipopt_tol1e-10"], *SETTINGS["aggressive"])
        tick()
        profile = profile_fractions(profile_repetition(envs[default], *SETTINGS["good"]))
        tick()
    finally:
        for env in envs.values():
            env.close()
        if other is not None:
            other.close()
    parallel = measure_scaling({"layers": scale_layers}, episode_length=scale_episode_length, rounds=rounds,
                               progress=tick, env_id=env_id) if scale_out else None

    def rel_diff(names: tuple[str, ...], a: str = default, b: str = "ipopt") -> dict[str, float]:
        return {k: max(_rel(per_setting[n][a]["kpi"][k], per_setting[n][b]["kpi"][k]) for n in names) for k in COMPARED}

    def speedup(slow: str, fast: str, setting: str) -> float:
        return per_setting[setting][slow]["solve_ms_median"] / per_setting[setting][fast]["solve_ms_median"]

    ratio = {n: per_setting[n][default]["repetition_s"] / on_other[n]["repetition_s"] for n in on_other}
    return {
        "env_id": env_id,
        "default_backend": default,
        "compared_backends": backends,
        "layers": layers,
        "primary_setting": "good",
        "headline": f"{default} vs {IPOPT_COMPILED}",
        "speedup_vs_ipopt_compiled": speedup(IPOPT_COMPILED, default, "good"),
        "speedup_vs_ipopt": speedup("ipopt", default, "good"),
        "ipopt_compiled_speedup_vs_ipopt": speedup("ipopt", IPOPT_COMPILED, "good"),
        "backends": {b: per_setting["good"][b] for b in backends},
        "speedup_vs_ipopt_compiled_per_setting": {n: speedup(IPOPT_COMPILED, default, n) for n in SETTINGS},
        "speedup_vs_ipopt_per_setting": {n: speedup("ipopt", default, n) for n in SETTINGS},
        "ipopt_compiled_speedup_vs_ipopt_per_setting": {n: speedup("ipopt", IPOPT_COMPILED, n) for n in SETTINGS},
        "solve_ms_max_over_settings": {b: max(per_setting[n][b]["solve_ms_max"] for n in SETTINGS) for b in backends},
        "kpi_rel_diff": rel_diff(AGREEMENT_SETTINGS),
        "kpi_rel_diff_vs_ipopt_compiled": rel_diff(AGREEMENT_SETTINGS, b=IPOPT_COMPILED),
        "kpi_rel_diff_settings": list(AGREEMENT_SETTINGS),
        "kpi_rel_diff_aggressive": rel_diff(("aggressive",)),
        "ipopt_compiled_vs_ipopt_kpi_rel_diff": rel_diff(tuple(SETTINGS), a=IPOPT_COMPILED),
        "ipopt_compiled_same_kpis_as_ipopt": all(
            per_setting[n][IPOPT_COMPILED]["kpi"] == per_setting[n]["ipopt"]["kpi"] for n in SETTINGS
        ),
        "ipopt_time_split_good": split,
        "ipopt_vs_ipopt_tol1e-10_aggressive": {
            k: _rel(chaos["kpi"][k], per_setting["aggressive"]["ipopt"]["kpi"][k]) for k in COMPARED
        },
        "settings": {n: {"Q": q, "R": r, **per_setting[n]} for n, (q, r) in SETTINGS.items()},
        "profile_fractions": profile,
        "scale_out": parallel,
        "compare_env": compare_env,
        "compare_env_settings": on_other or None,
        "repetition_cost_ratio": ratio or None,
        "repetition_cost_ratio_note": None if not ratio else (
            f"repetition_s of {default} on {env_id} / on {compare_env}, same process, interleaved"),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "peak_rss_mb_note": "this process holds three environments (IPOPT, compiled IPOPT, default backend)"
                            + ("" if other is None else f" and the default backend's on {compare_env}"),
        "machine": machine(load_start),
    }


def run_profile(layers: int = 4, setting: str = "good", repeats: int = 5, env_id: str = DEFAULT_ENV_ID
                ) -> dict[str, Any]:
    """Profile one repetition of the default backend (:func:`profile_repetition`) on ``env_id`` at a setting of
    :data:`SETTINGS`.

    Before it, ``repeats`` repetitions without the timing hook give the real-time factor (``rtf``: their
    median; ``rtf_all``: each, in order). After it, PyBullet's own calls of as many control steps, alone
    (:meth:`~winding_env.envs.tetra_winding.TetraWindingEnv.physics_floor_s`), give the floor of a repetition with
    this plant on this machine: ``physics_floor_s`` and ``rtf_ceiling``, the real-time factor no change of the
    Python around those calls can pass.
    """
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; one of {', '.join(SETTINGS)}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    load_start = os.getloadavg()
    env: Any = gym.make(env_id, layers=layers)
    try:
        q, r = SETTINGS[setting]
        first = time_repetition(env, q, r)  # once untimed: first-call costs stay out of the profile
        rtf = [time_repetition(env, q, r)["rtf"] for _ in range(repeats)]
        profile = profile_repetition(env, q, r)
        backend = env.unwrapped.config.controller.solver
        floor = env.unwrapped.physics_floor_s(profile["steps"])
        sim_time = first["rtf"] * first["repetition_s"]
    finally:
        env.close()
    return {"env_id": env_id, "backend": backend, "layers": layers, "setting": setting, "Q": q, "R": r, **profile,
            "rtf": float(np.median(rtf)), "rtf_all": rtf, "physics_floor_s": floor, "rtf_ceiling": sim_time / floor,
            "machine": machine(load_start)}


def profile_text(profile: dict[str, Any]) -> str:
    """The split of a :func:`run_profile` as a small table."""
    labels = {"plant": "plant (step, TCP, tool axis)", "nmpc_solve": "NMPC solve (backend)",
              "nmpc_parameters": "NMPC parameters (M, h, warm start)", "loop": "loop (noise, logging, checks)",
              "outside_loop": "env outside the loop (reset, KPIs)"}
    total, steps = profile["repetition_s"], profile["steps"]
    m = profile["machine"]
    lines = [f"profile: one repetition of {profile['backend']} on {profile.get('env_id', DEFAULT_ENV_ID)} "
             f"({profile['setting']}: Q={profile['Q']:g}, R={profile['R']:g}; layers={profile['layers']}): "
             f"{steps} control steps, {total:.3f} s (the rollout's Python loop: a timing hook turns its compiled "
             f"loop off)",
             f"{'part':<38} {'s':>8} {'share':>7} {'ms/step':>8}"]
    for part in PROFILE_PARTS:
        sec = profile["seconds"][part]
        lines.append(f"{labels[part]:<38} {sec:8.3f} {100 * sec / total:6.1f}% {1e3 * sec / max(steps, 1):8.4f}")
    if "rtf" in profile:
        rtf = profile["rtf_all"]
        lines.append(f"real-time factor without the timing hook (the compiled loop where it runs): median "
                     f"{profile['rtf']:.1f} of {len(rtf)} repetitions (min {min(rtf):.1f}, max {max(rtf):.1f})")
    if "physics_floor_s" in profile:
        floor = profile["physics_floor_s"]
        lines.append(f"PyBullet's own calls alone: {floor:.3f} s, {1e3 * floor / max(steps, 1):.4f} ms/step: "
                     f"a real-time factor of {profile['rtf_ceiling']:.1f} at most with this plant on this machine")
    lines.append(f"load average {' '.join(f'{x:.2f}' for x in m['loadavg_start'])} at the start, "
                 f"{' '.join(f'{x:.2f}' for x in m['loadavg_end'])} at the end ({m['cores']} cores)")
    return "\n".join(lines)


def markdown_table(result: dict[str, Any]) -> str:
    """The per-setting results as the Markdown table of the Performance page."""
    lines = [
        "| setting (Q, R) | backend | solve ms median / p99 / max | repetition s | real-time factor "
        "| RMSE mm | max mm | RMS du rad/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, entry in result["settings"].items():
        for backend in result["compared_backends"]:
            b = entry[backend]
            k = b["kpi"]
            lines.append(
                f"| {name} ({entry['Q']:g}, {entry['R']:g}) | {backend} | {b['solve_ms_median']:.3f} / "
                f"{b['solve_ms_p99']:.3f} / {b['solve_ms_max']:.2f} | {b['repetition_s']:.2f} | {b['rtf']:.1f} "
                f"| {k['rmse_mm']:.4f} | {k['max_error_mm']:.4f} | {k['rms_du']:.5f} |"
            )
    return "\n".join(lines)


def summary_text(result: dict[str, Any]) -> str:
    """The headline speed-ups and IPOPT's time split, in words."""
    default, good, split = result["default_backend"], result["backends"], result["ipopt_time_split_good"]
    env_id = result.get("env_id", DEFAULT_ENV_ID)
    lines = [
        f"on {env_id}: {default} per solve (median, good setting): {result['speedup_vs_ipopt_compiled']:.0f}x "
        "faster than "
        f"compiled IPOPT ({good[default]['solve_ms_median']:.3f} ms against "
        f"{good[IPOPT_COMPILED]['solve_ms_median']:.3f} ms), {result['speedup_vs_ipopt']:.0f}x faster than "
        f"plain IPOPT ({good['ipopt']['solve_ms_median']:.3f} ms); compiling makes IPOPT "
        f"{result['ipopt_compiled_speedup_vs_ipopt']:.2f}x faster, same KPIs: "
        f"{result['ipopt_compiled_same_kpis_as_ipopt']}"
    ]
    for b, entry in split.items():
        lines.append(
            f"{b}: mean solve {entry['solve_ms_mean']:.3f} ms = NLP functions "
            f"{entry['nlp_functions_ms_mean']:.3f} ms + IPOPT and call overhead {entry['rest_ms_mean']:.3f} ms "
            f"({entry['iterations_mean']:.2f} iterations)"
        )
    diff = result["kpi_rel_diff_vs_ipopt_compiled"]
    lines.append(f"{default} against compiled IPOPT, largest relative KPI difference over "
                 f"{', '.join(result['kpi_rel_diff_settings'])}: "
                 + ", ".join(f"{k} {100 * v:.3f} %" for k, v in diff.items()))
    ratio = result.get("repetition_cost_ratio")
    if ratio:
        other = result["compare_env_settings"]
        lines.append(
            f"one repetition of {default} on {env_id} against {result['compare_env']} (same run, interleaved): "
            + ", ".join(f"{n} {good_s:.2f} s / {other[n]['repetition_s']:.2f} s = {ratio[n]:.2f}x"
                        for n, good_s in ((n, result['settings'][n][default]['repetition_s']) for n in ratio))
            + f"; largest {max(ratio.values()):.2f}x")
    return "\n".join(lines)


def scale_out_text(parallel: dict[str, Any], scale_layers: int) -> str:
    """The scale-out measurement (``result["scale_out"]``) in words and its Markdown tables."""
    return (f"scale-out, {parallel['episodes']} benchmark episodes of {parallel['episode_length'] + 1} "
            f"repetitions (layers={scale_layers}), median of {parallel['rounds']} alternating rounds; "
            f"same KPIs as serial: {parallel['same_kpis_as_serial']}; dask 2 workers / process 2 workers: "
            f"{parallel['dask_2_vs_process_2']:.3f}\n\n" + scaling_markdown(parallel))


#: The worker of :func:`run_against`, run with ``python -c`` in a checkout (its working directory and
#: ``PYTHONPATH``): it uses only the public API (``gym.make``, ``reset`` with weights, ``info["trajectory"]``,
#: ``info["kpi"]``, ``physics_floor_s``), so that it runs on older commits too. Its answers are the lines of
#: its stdout that start with :data:`WORKER_MARK` (PyBullet prints to stdout as well).
WORKER_MARK = "@@tetrawinding-rtf "
WORKER_SOURCE = """
import json, os, sys, time
import gymnasium as gym
import numpy as np
import winding_env
MARK, KEYS = @MARK@, @KEYS@
def say(obj):
    sys.stdout.write(MARK + json.dumps(obj) + "\\n")
    sys.stdout.flush()
say({"imported": os.path.realpath(getattr(winding_env, "__file__", None) or "namespace package")})
envs = {}
for line in sys.stdin:
    cmd = json.loads(line)
    if cmd["op"] == "quit":
        break
    key = (cmd["env"], cmd["layers"])
    if key not in envs:
        envs[key] = gym.make(cmd["env"], layers=cmd["layers"])
    env = envs[key]
    if cmd["op"] == "rep":
        options = {"Q": np.full(3, float(cmd["Q"])), "R": np.full(6, float(cmd["R"]))}
        start, cpu = time.perf_counter(), time.process_time()
        _, info = env.reset(options=options)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        t = info["trajectory"]["t"]
        say({"wall_s": wall, "cpu_s": cpu, "sim_s": float(t[-1] - t[0]), "steps": int(len(t) - 1),
             "kpi": {k: float(info["kpi"][k]) for k in KEYS}})
    else:
        say({"floor_s": float(env.unwrapped.physics_floor_s(int(cmd["steps"])))})
for env in envs.values():
    env.close()
""".replace("@MARK@", repr(WORKER_MARK)).replace("@KEYS@", repr(KPI_KEYS))


class _Worker:
    """A process timing repetitions in one checkout (:data:`WORKER_SOURCE`)."""

    def __init__(self, checkout: str, python: str) -> None:
        import subprocess

        self.checkout = os.path.realpath(checkout)
        env = {**os.environ, "PYTHONPATH": self.checkout}
        self._proc = subprocess.Popen([python, "-c", WORKER_SOURCE], cwd=self.checkout, env=env, text=True,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.imported = str(self._read()["imported"])
        package = os.path.join(self.checkout, "winding_env") + os.sep
        if not self.imported.startswith(package):
            self.close()
            raise RuntimeError(f"the worker in {self.checkout} imported {self.imported}, not its own winding_env")

    def _read(self) -> dict[str, Any]:
        import json

        assert self._proc.stdout is not None
        for line in self._proc.stdout:
            if line.startswith(WORKER_MARK):
                out: dict[str, Any] = json.loads(line[len(WORKER_MARK):])
                return out
        raise RuntimeError(f"the worker in {self.checkout} exited with status {self._proc.wait()}")

    def ask(self, **cmd: Any) -> dict[str, Any]:
        import json

        assert self._proc.stdin is not None
        self._proc.stdin.write(json.dumps(cmd) + "\n")
        self._proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self._proc.poll() is None:
            assert self._proc.stdin is not None
            try:
                self._proc.stdin.write('{"op": "quit"}\n')
                self._proc.stdin.close()
            except OSError:
                pass
            try:
                self._proc.wait(timeout=60)
            except Exception:
                self._proc.kill()
                self._proc.wait()


def run_against(against: str, layers: int = 4, setting: str = "good", repeats: int = 5,
                env_id: str = DEFAULT_ENV_ID, here: str | None = None, python: str | None = None,
                progress: Callable[[], object] | None = None) -> dict[str, Any]:
    """The real-time factor of this checkout against another one's, side by side in one run.

    Two worker processes (:data:`WORKER_SOURCE`), one per checkout (``here``: this one, found from the
    imported package; ``against``: the other, e.g. ``git worktree add /tmp/base <commit>``), each with its
    own ``PYTHONPATH`` and working directory, the same interpreter, and a check of which package each
    imported. Each builds ``env_id`` once and runs one untimed repetition; then ``repeats`` rounds of one
    repetition in each, one at a time and alternating which goes first (ABBA), so that a change of the
    machine's load hits both alike. Last, each times PyBullet's own calls of as many control steps
    (``physics_floor_s``, as ``--profile``).

    Returns:
        Per side (``base``: ``against``; ``new``: ``here``): the checkout, the package imported, the real-time
        factors of the rounds and their median, the median CPU time of a repetition (``time.process_time``), the
        floor and the ceiling it gives; ``rtf_ratio`` (median new / median base), the per-round ratios and their
        median, ``cpu_ratio`` (median CPU time base / new: less sensitive to other processes' load), whether the
        KPIs agree exactly, the machine.

    Raises:
        ValueError: For an unknown setting, a bad ``repeats`` or the same checkout twice.
        RuntimeError: If a worker fails or imports another checkout's package.
    """
    import sys

    import winding_env

    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; one of {', '.join(SETTINGS)}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be a positive integer, got {repeats!r}")
    here = here or os.path.dirname(os.path.dirname(os.path.realpath(winding_env.__file__)))
    if os.path.realpath(here) == os.path.realpath(against):
        raise ValueError(f"the checkout to compare against is this one: {here}")
    tick = progress or (lambda: None)
    load_start = os.getloadavg()
    q, r = SETTINGS[setting]
    workers: dict[str, _Worker] = {}
    try:
        workers["base"] = _Worker(against, python or sys.executable)
        workers["new"] = _Worker(here, python or sys.executable)
        names = list(workers)
        for name in names:  # once untimed: planning, compiling and first-call costs stay out of it
            workers[name].ask(op="rep", env=env_id, layers=layers, Q=q, R=r)
        tick()
        runs: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
        for i in range(repeats):
            for name in names if i % 2 == 0 else names[::-1]:
                runs[name].append(workers[name].ask(op="rep", env=env_id, layers=layers, Q=q, R=r))
            tick()
        steps = runs["new"][0]["steps"]
        floors = {name: workers[name].ask(op="floor", env=env_id, layers=layers, steps=steps)["floor_s"]
                  for name in names}
        tick()
        imported = {name: w.imported for name, w in workers.items()}
        checkouts = {name: w.checkout for name, w in workers.items()}
    finally:
        for w in workers.values():
            w.close()
    sides: dict[str, dict[str, Any]] = {}
    for name, reps in runs.items():
        rtf = [x["sim_s"] / x["wall_s"] for x in reps]
        sim = reps[0]["sim_s"]
        sides[name] = {"checkout": checkouts[name], "imported": imported[name], "rtf": float(np.median(rtf)),
                       "rtf_all": rtf, "repetition_s": float(np.median([x["wall_s"] for x in reps])),
                       "cpu_s": float(np.median([x["cpu_s"] for x in reps])), "cpu_all": [x["cpu_s"] for x in reps],
                       "physics_floor_s": floors[name], "rtf_ceiling": sim / floors[name]}
    per_round = [n / b for n, b in zip(sides["new"]["rtf_all"], sides["base"]["rtf_all"], strict=True)]
    kpis = [x["kpi"] for reps in runs.values() for x in reps]
    return {"env_id": env_id, "layers": layers, "setting": setting, "Q": q, "R": r, "repeats": repeats,
            "steps": steps, "base": sides["base"], "new": sides["new"],
            "rtf_ratio": sides["new"]["rtf"] / sides["base"]["rtf"], "rtf_ratio_per_round": per_round,
            "rtf_ratio_per_round_median": float(np.median(per_round)),
            "cpu_ratio": sides["base"]["cpu_s"] / sides["new"]["cpu_s"],
            "same_kpis": all(k == kpis[0] for k in kpis), "machine": machine(load_start)}


def against_text(result: dict[str, Any]) -> str:
    """A :func:`run_against` result as a small table and a line of verdict."""
    m = result["machine"]
    lines = [f"side by side on {result['env_id']} ({result['setting']}: Q={result['Q']:g}, R={result['R']:g}; "
             f"layers={result['layers']}; {result['steps']} control steps), {result['repeats']} alternating "
             f"rounds, one repetition per checkout each",
             f"{'checkout':<10} {'real-time factor: median (min-max)':<36} {'repetition s':>12} "
             f"{'PyBullet alone ms/step':>23} {'ceiling':>8}  imported"]
    for name in ("base", "new"):
        s = result[name]
        lines.append(f"{name:<10} {s['rtf']:6.2f} ({min(s['rtf_all']):.2f}-{max(s['rtf_all']):.2f}){'':<20} "
                     f"{s['repetition_s']:12.3f} {1e3 * s['physics_floor_s'] / max(result['steps'], 1):23.4f} "
                     f"{s['rtf_ceiling']:8.1f}  {s['imported']}")
    lines.append(f"ratio new / base of the medians: {result['rtf_ratio']:.3f}; median of the per-round ratios "
                 f"{result['rtf_ratio_per_round_median']:.3f} (min {min(result['rtf_ratio_per_round']):.3f}, "
                 f"max {max(result['rtf_ratio_per_round']):.3f}); by CPU time (median base / median new): "
                 f"{result['cpu_ratio']:.3f}; the same KPIs in every repetition: {result['same_kpis']}")
    lines.append(f"load average {' '.join(f'{x:.2f}' for x in m['loadavg_start'])} at the start, "
                 f"{' '.join(f'{x:.2f}' for x in m['loadavg_end'])} at the end ({m['cores']} cores)")
    return "\n".join(lines)
