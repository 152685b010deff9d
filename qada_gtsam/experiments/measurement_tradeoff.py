"""``qada montecarlo measurements``: the normalized differences against the raw RSS on the same
bench draws, matched and under the two misspecifications that decide between them (a wrong LED
shape, a fluctuating power), with the winner of each setting."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from qada_gtsam.experiments.calibration_study import CalibrationStudy, run_calibration_study

#: Settings of the truth: (name, study fields).
SETTINGS = (("matched", {}),
            ("order 1.2, assumed 1", {"true_lambertian_order": 1.2}),
            ("sigma_kappa 0.0667", {"power_sigma": 0.0667}))
#: Estimators: (name, study fields); the rss ones model sigma_kappa unless told otherwise.
ESTIMATORS = (("normdiff", {}),
              ("rss", {"measurement": "rss"}),
              ("rss, shared order", {"measurement": "rss", "lambertian_order": "shared"}),
              ("rss, sigma_kappa ignored", {"measurement": "rss", "rss_power_sigma": 0.0}))
#: The bound each estimator's RMSE is set against.
OWN_BOUND = {"normdiff": "rmcrb", "rss": "rcrb_rss", "rss, shared order": "rcrb_rss",
             "rss, sigma_kappa ignored": "rcrb_rss"}


@dataclass(frozen=True)
class TradeoffStudy:
    """``trials`` bench draws (the same in every cell) per setting at ``snr_db``; ``exact_bounds``
    computes the normalized differences' exact MCRB (else its high-SNR form, eq. 35)."""

    trials: int = 300
    seed: int = 0
    snr_db: float = 55.0
    moment_draws: int = 4000
    exact_bounds: bool = True

    def cells(self) -> list[tuple[str, str, CalibrationStudy]]:
        """(setting, estimator, study) of every cell that means something (the fluctuation
        variants only where there is one)."""
        base = CalibrationStudy(trials=self.trials, seed=self.seed, snr_db=self.snr_db,
                                moment_draws=self.moment_draws, exact_bounds=self.exact_bounds)
        out = []
        for setting, truth in SETTINGS:
            for estimator, fields in ESTIMATORS:
                if "rss_power_sigma" in fields and "power_sigma" not in truth:
                    continue
                out.append((setting, estimator, replace(base, **truth, **fields)))
        return out


def run_tradeoff(study: TradeoffStudy, progress: Callable[[int], None] | None = None) -> dict:
    """Per setting and estimator: km and h RMSE (m), the estimator's own bound, failures; per
    setting the winner of km and of h (lowest RMSE)."""
    rows: dict[str, dict] = {}
    done = 0
    for setting, estimator, cell in study.cells():
        def tick(count: int, offset: int = done) -> None:
            if progress:
                progress(offset + count)
        result = run_calibration_study(cell, progress=tick)
        done += cell.trials
        bound = OWN_BOUND[estimator]
        if estimator != "normdiff" and "rmcrb_rss" in result["h"]:
            bound = "rmcrb_rss"  # a fixed, misspecified order: the bound with the bias
        if not study.exact_bounds and bound == "rmcrb":
            bound = "rmcrb_high_snr"
        rows.setdefault(setting, {})[estimator] = {
            quantity: {"rmse": result[quantity]["rmse"], "bound": result[quantity][f"{bound}"]}
            for quantity in ("km", "h")} | {"bound_name": bound,
                                            "failures": result["failures"]["count"]}
    for cells in rows.values():
        cells["winner"] = {quantity: min((name for name in cells if name != "winner"),
                                         key=lambda name: cells[name][quantity]["rmse"])
                           for quantity in ("km", "h")}
    return {"rows": rows, "settings": {"trials": study.trials, "seed": study.seed,
                                       "snr_db": study.snr_db, "bench": "NL = 25, NT = 4, "
                                       "theta_beta = pi/9"}}


def tradeoff_work(study: TradeoffStudy) -> int:
    """Draws :func:`run_tradeoff` runs (its progress total)."""
    return sum(cell.trials for _, _, cell in study.cells())
