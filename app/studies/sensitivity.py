"""Sensitivity designs of a study: SALib's samples of its parameter spans and the indices of every output.

sobol: Saltelli's extension of the Sobol' sequence (Saltelli 2002, Comput. Phys. Commun. 145:280; SALib
`sample.sobol`, scrambled, seeded), first-order and total indices only (calc_second_order=False: N x (D + 2)
members for D parameters), analysed by `analyze.sobol` into S1 and ST with their 95 % bootstrap confidence
half-widths (S1_conf, ST_conf). morris: Morris' elementary-effects trajectories (Morris 1991, Technometrics 33:161;
SALib `sample.morris`, r trajectories on p levels: r x (D + 1) members), analysed by `analyze.morris` into mu*
(Campolongo 2007's mean absolute effect, in the output's unit), its confidence half-width, mu and sigma.

Indices need every member's output: an output missing in any member (a failed member, a value that is not finite)
gets `skipped` with the count instead of indices, as does an output
of one value throughout (no variance to apportion), and a cancelled study has no indices (its design is incomplete).
"""

import numpy as np

from app.studies.study import Study

CONFIDENCE = 0.95
"""Confidence level of the bootstrap intervals."""
RESAMPLES = 200
"""Bootstrap resamples per index."""


def problem(study: Study) -> dict:
    """SALib's problem definition: the study's parameters in their order, bounded by their spans."""
    names = list(study.parameters)
    return {"num_vars": len(names), "names": names,
            "bounds": [[study.parameters[n].low, study.parameters[n].high] for n in names]}


def sample(study: Study) -> np.ndarray:
    """SALib's sample for the study's design and seed: a row per member, a column per parameter."""
    design = study.design
    if design.kind == "sobol":
        from SALib.sample import sobol

        return sobol.sample(problem(study), design.n, calc_second_order=False, scramble=True, seed=design.seed)
    from SALib.sample import morris

    return morris.sample(problem(study), design.trajectories, num_levels=design.levels, seed=design.seed)


def _plain(result, keys: tuple[str, ...], names: list[str]) -> dict:
    """{parameter: {key: float}} of a SALib result dict."""
    return {name: {key: float(result[key][i]) for key in keys} for i, name in enumerate(names)}


def indices(study: Study, inputs: np.ndarray, outputs: dict[str, np.ndarray]) -> dict:
    """{method, confidence, outputs: {output: {parameter: indices} | {skipped: why}}} of the members' inputs (rows of
    the sample, in member order) and each output's values (np.nan where a member has none)."""
    names = list(study.parameters)
    spec, design = problem(study), study.design
    analysed = {}
    for output, values in outputs.items():
        y = np.asarray(values, dtype=float)
        missing = int(np.count_nonzero(~np.isfinite(y)))
        if missing:
            analysed[output] = {"skipped": f"{missing} of {len(y)} members have no value"}
            continue
        if np.ptp(y) == 0:
            analysed[output] = {"skipped": f"the same value {y[0]:g} in every member (no variance to apportion)"}
            continue
        if design.kind == "sobol":
            from SALib.analyze import sobol

            result = sobol.analyze(spec, y, calc_second_order=False, num_resamples=RESAMPLES,
                                   conf_level=CONFIDENCE, seed=design.seed)
            analysed[output] = _plain(result, ("S1", "S1_conf", "ST", "ST_conf"), names)
        else:
            from SALib.analyze import morris

            result = morris.analyze(spec, inputs, y, num_resamples=RESAMPLES, conf_level=CONFIDENCE,
                                    num_levels=design.levels, seed=design.seed)
            analysed[output] = _plain(result, ("mu_star", "mu_star_conf", "mu", "sigma"), names)
    return {"method": design.kind, "confidence": CONFIDENCE, "parameters": names, "outputs": analysed}
