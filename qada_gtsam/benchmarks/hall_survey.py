"""The hall on Dask (issue 28): the building-scale survey distributed against one process.

The synthetic hall (:mod:`~qada_gtsam.scenarios.hall`: 200 LEDs over 40 m x 20 m at 4 m,
``logs`` ground-robot logs of ``duration_s`` along its aisles, 5 W), its map surveyed to
``map_std`` per axis. Each job runs in its own process (its time and peak resident memory its
own): ``single``, the joined logs surveyed in one process
(:func:`~qada_gtsam.pipelines.survey.survey_logs`, the logs simulated there first, outside the
time); ``dask``, the same survey with each log a part on a ``LocalCluster`` of 1 and of 2
worker processes (one thread each), every part simulating its log where it is, the client's peak
memory its own. Reported: the times, the speed-up of 2 workers over 1, the client's peak against
the single process's, the LED system's size, and the largest difference of the refined LEDs
between the two. The OpenCV SQPnP rate before and after says how fast the machine was.
"""

from __future__ import annotations

import argparse
import importlib
import json
import resource
import subprocess
import sys
import time

import numpy as np

from qada_gtsam.benchmarks.timing import sqpnp_rate

#: The full run's hall: logs and their length, s.
HALL_LOGS, HALL_DURATION_S = 20, 120.0
#: The survey's error per axis, m, and its seed.
MAP_STD, MAP_SEED = 0.01, 5


def _surveyed():
    from qada_gtsam.scenarios.hall import hall_led_map

    true_map = hall_led_map()
    offsets = np.random.default_rng([28, MAP_SEED]).normal(0.0, MAP_STD, true_map.positions.shape)
    return true_map, true_map.with_positions(true_map.positions + offsets,
                                             np.tile(MAP_STD**2 * np.eye(3),
                                                     (len(true_map), 1, 1)))


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_single(logs: int, duration_s: float) -> dict:
    """The ``single`` job (module docstring)."""
    from qada_gtsam.pipelines.survey import survey_logs
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.simulated_logs import hall_log

    true_map, surveyed = _surveyed()
    simulated = [hall_log(log, logs=logs, duration_s=duration_s) for log in range(logs)]
    receiver = simulated[0].receiver
    data = [log_epochs(s.log, surveyed, receiver) for s in simulated]
    simulated = None
    start = time.perf_counter()
    result = survey_logs(data, receiver, surveyed)
    seconds = time.perf_counter() - start
    return _answer(result, true_map, surveyed, seconds, sum(len(d.stamps_ns) for d in data))


def run_dask(logs: int, duration_s: float, workers: int) -> dict:
    """The ``dask`` job (module docstring) on ``workers`` local worker processes."""
    from dask.distributed import Client, LocalCluster

    from qada_gtsam.simulated_logs import HallLogSource, hall_log
    from qada_gtsam.smoothing.distributed_survey import dask_parts, survey_distributed

    true_map, surveyed = _surveyed()
    receiver = hall_log(0, duration_s=0.1).receiver
    sources = [HallLogSource(log, logs, duration_s) for log in range(logs)]
    with (LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                       dashboard_address=None) as cluster, Client(cluster) as client):
        # each worker's imports (gtsam, scipy, the package: 1.6 s) are its start, not the survey's
        client.run(importlib.import_module, "qada_gtsam.simulated_logs")
        client.run(importlib.import_module, "qada_gtsam.smoothing.distributed_survey")
        start = time.perf_counter()
        parts = dask_parts(client, sources, receiver, surveyed)
        loaded = time.perf_counter() - start
        result = survey_distributed(parts, surveyed)
        seconds = time.perf_counter() - start
    answer = _answer(result, true_map, surveyed, seconds, None)
    answer["load_s"] = loaded
    answer["solve_s"] = seconds - loaded
    return answer


def _answer(result, true_map, surveyed, seconds: float, epochs) -> dict:
    refined = np.array([led.refined for led in result.leds])
    error = result.led_map.positions[refined] - true_map.positions[refined]
    before = surveyed.positions[refined] - true_map.positions[refined]
    return {"seconds": seconds, "peak_mb": _peak_mb(), "epochs": epochs,
            "iterations": result.iterations, "refined_leds": int(refined.sum()),
            "led_system_mb": result.led_covariance.nbytes / 1e6,
            "led_rms_before_m": float(np.sqrt(np.mean(np.sum(before**2, axis=1)))),
            "led_rms_after_m": float(np.sqrt(np.mean(np.sum(error**2, axis=1)))),
            "positions": result.led_map.positions.tolist()}


def _job(arguments: list[str]) -> dict:
    done = subprocess.run([sys.executable, "-m", "qada_gtsam.benchmarks.hall_survey", "--job",
                           *arguments], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"hall benchmark job {arguments} failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def hall_survey(logs: int = HALL_LOGS, duration_s: float = HALL_DURATION_S, *,
                interleaved: bool = True, status=lambda text: None) -> dict:
    """The benchmark of the module docstring. The two cluster sizes run ``interleaved`` (1, 2,
    2, 1 workers: ABBA), the OpenCV SQPnP rate measured between the jobs, and each size's time
    is the mean of its two: the machine's speed drifts within a run (on 2026-12-18 SQPnP went
    from 7 200/s to 14 400/s during one run, and 1 worker before 2 gave 2.1 x); without, one
    job each."""
    rates = [sqpnp_rate()]
    result = {"logs": logs, "duration_s": duration_s, "sqpnp_per_s_before": rates[0]}
    rows, runs = {}, {"dask_1": [], "dask_2": []}
    order = ["dask_1", "dask_2", "dask_2", "dask_1"] if interleaved else ["dask_1", "dask_2"]
    status("hall survey: single")
    rows["single"] = _job(["single", str(logs), str(duration_s)])
    for name in order:
        status(f"hall survey: {name}")
        runs[name].append(_job(["dask", name[-1], str(logs), str(duration_s)]))
        rates.append(sqpnp_rate())
    result["sqpnp_per_s_after"] = rates[-1]
    result["sqpnp_per_s_between_jobs"] = rates
    for name, done in runs.items():
        rows[name] = done[0]
        for key in ("seconds", "load_s", "solve_s"):
            rows[name][f"{key}_runs"] = [run[key] for run in done]
            rows[name][key] = float(np.mean(rows[name][f"{key}_runs"]))
        rows[name]["peak_mb"] = max(run["peak_mb"] for run in done)
    single = np.array(rows["single"]["positions"])
    for name in ("dask_1", "dask_2"):
        rows[name]["max_led_difference_m"] = float(max(
            np.max(np.abs(np.array(run["positions"]) - single)) for run in runs[name]))
    for row in rows.values():
        row.pop("positions")
    result["rows"] = rows
    result.update({
        "max_led_difference_m": max(rows[n]["max_led_difference_m"] for n in ("dask_1", "dask_2")),
        "speedup_2_workers": rows["dask_1"]["seconds"] / rows["dask_2"]["seconds"],
        "speedup_2_workers_solve": rows["dask_1"]["solve_s"] / rows["dask_2"]["solve_s"],
        "client_peak_mb": rows["dask_2"]["peak_mb"],
        "single_peak_mb": rows["single"]["peak_mb"],
        "led_system_mb": rows["dask_2"]["led_system_mb"]})
    return result


def main(argv: list[str] | None = None) -> None:
    """``python -m qada_gtsam.benchmarks.hall_survey [--logs 20 --duration 120]`` prints the
    benchmark's JSON (``--job`` runs one of its jobs)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", type=int, default=HALL_LOGS)
    parser.add_argument("--duration", type=float, default=HALL_DURATION_S)
    parser.add_argument("--once", action="store_true",
                        help="each cluster size once (default: 1, 2, 2, 1 workers)")
    parser.add_argument("--job", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.job:
        kind, *rest = args.job
        if kind == "single":
            answer = run_single(int(rest[0]), float(rest[1]))
        else:
            answer = run_dask(int(rest[1]), float(rest[2]), int(rest[0]))
        print(json.dumps(answer))
        return
    print(json.dumps(hall_survey(args.logs, args.duration, interleaved=not args.once,
                                 status=lambda text: print(text, file=sys.stderr, flush=True)),
                     indent=2))


if __name__ == "__main__":
    main()
