"""Which policy for this cell: the rule shared by the simulator's paired evaluation
(runtime/experiments/evaluation.py, `hrc-cell evaluate`, `demo`, the suite) and the off-policy
estimate from a recording (runtime/ope.py, `hrc-cell evaluate --data`). A heuristic needs no
data and no training, so it is kept unless the best learned policy is faster by more than 2
standard errors of the difference."""

from __future__ import annotations

from collections.abc import Callable

HEURISTICS = ("random", "round-robin", "reactive", "nearest-reactive")
EVALUATION_ONLY = ("oracle",)


def recommendation(mean: dict[str, float],
                   compare_fn: Callable[[str, str], tuple[float, float]],
                   where: str = "", no_data: str = "", se_of: str = "") -> dict:
    """The rule of :func:`runtime.experiments.evaluation.recommend` on policies' mean exec
    times per task ``mean`` [s], with
    ``compare_fn(a, b)`` -> (a's mean minus b's [s], its standard error); ``where``,
    ``no_data`` and ``se_of`` fit the text to where the figures come from (the simulator's
    paired runs, or a log's estimates: runtime/ope.py)."""
    heur = {k: v for k, v in mean.items() if k in HEURISTICS}
    learned = {k: v for k, v in mean.items() if k not in HEURISTICS}
    best = min(mean, key=mean.get) if mean else None
    out = {"best": best, "best_learned": None, "best_heuristic": None,
           "learned_vs_heuristic": None, "margin_s": None, "margin_se_s": None,
           "heuristic_as_good": None, "heuristic_faster": None,
           "text": f"best policy here{where}: {best}" if best else ""}
    if not heur or not learned:
        return out
    bl, bh = min(learned, key=learned.get), min(heur, key=heur.get)
    diff, se = compare_fn(bh, bl)  # > 0: the learned policy is faster
    as_good = not (diff > 2.0 * se)
    out.update(best_learned=bl, best_heuristic=bh,
               learned_vs_heuristic=round(learned[bl] / heur[bh], 4),
               margin_s=round(diff, 3), margin_se_s=round(se, 3), heuristic_as_good=as_good,
               heuristic_faster=bool(-diff > 2.0 * se))
    if as_good:
        out["best"] = bh
        rel = "faster than" if out["heuristic_faster"] else "as good as"
        out["text"] = (f"best policy here{where}: {bh} ({no_data}no training needed). The "
                       f"heuristic {bh} is {rel} the best learned policy, {bl}: "
                       f"{heur[bh]:.2f} s against {learned[bl]:.2f} s per task, a difference of "
                       f"{diff:+.2f} s (standard error {se:.2f} s{se_of}).")
    else:
        out["best"] = bl
        out["text"] = (f"best policy here{where}: {bl}, {learned[bl]:.2f} s per task against "
                       f"{heur[bh]:.2f} s for the best heuristic, {bh}: "
                       f"{learned[bl] / heur[bh]:.2f}x its time ({diff:.2f} s per task faster, "
                       f"standard error {se:.2f} s{se_of}).")
    return out
