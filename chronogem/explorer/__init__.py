"""ChronoGEM (Algorithm 1 of the paper): N states; at each of T steps branch K uniform actions from each,
fit a density model on the N*K next observations (or their intrinsic coordinates, ``density_on``), and
keep N of them drawn with probability proportional to 1/density. After T steps the N states approximate a
uniform sample of what is reachable in T steps.

Simulation, branching and resampling stay on the device in JAX; only what the density sees goes to torch
and only the N survivor indices come back, both through ``chronogem.bridge``. The jitted step is compiled
once (its shapes never change) and reused for all T steps.

Resampling weights are computed in log space, ``log w = -temperature * log_prob``, optionally bounded
(``max_log_weight_ratio``). A candidate whose physics holds NaN/inf or whose observation leaves
``max_abs_obs`` gets zero weight (an inverse-density resampler would otherwise love such outliers), is
counted, is never fitted on and never survives; so is a candidate that the optional prior rejects.
"""

from chronogem.explorer.config import (FEW_FIT_UPDATES, ExplorerConfig, Prior, compiles_density, env_config,
                                       env_defaults, env_prior, few_updates_warning, fit_updates_per_step,
                                       torso_above)
from chronogem.explorer.result import Ancestry, ExploreResult, StepStats, gather_result, replay, save_result
from chronogem.explorer.run import Explorer
from chronogem.explorer.weights import WeightSummary, ess, log_weights, resample, tempered_exponent, weight_exponent

__all__ = ["Ancestry", "ExploreResult", "Explorer", "ExplorerConfig", "FEW_FIT_UPDATES", "Prior", "StepStats",
           "WeightSummary", "compiles_density", "env_config", "env_defaults", "env_prior", "ess",
           "few_updates_warning", "fit_updates_per_step", "gather_result", "log_weights", "replay", "resample",
           "save_result", "tempered_exponent", "torso_above", "weight_exponent"]
