"""
What issue 39's evidence runs and how it decides (:mod:`benchmarks.evidence` runs it, :mod:`benchmarks.evidence_report`
reads it): the agents, envs, seeds and protocol, where the records go, and the decision rules, written down before
the first run.
"""

from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "evidence" / "runs"
RANDOM_RUNS = RESULTS / "evidence" / "random"
OUTPUT = RESULTS / "evidence.md"
ENVS = ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4"]
SEEDS = list(range(10))
CHECKPOINTS = [5000 * k for k in range(1, 11)]
EVAL_EPISODES = 10
RANDOM_EPISODES = 100
#: Row label -> the :data:`benchmarks.agents.AGENTS` name it trains. SAC has the cpu preset's widths (2 x 128, SB3's
#: learning rate, batch 256); the model-based agents are ``preset="cpu"`` with today's defaults (the ``in_range``
#: trust rule), the last two are the questions' controls.
AGENTS = {
    "SAC": "SAC-small",
    "SACSVG-H3": "SACSVG-H3-in_range-small",
    "InvariantSACSVG-H3": "InvariantSACSVG-H3-in_range-small",
    "InvariantSACSVG-H3-w0": "InvariantSACSVG-H3-in_range-w0-small",  # invariance_weight=0: no invariance term
    "SACSVG-H3-no-trust": "SACSVG-H3-small",  # expansion_trust=None: SAC-SVG's literal expansion
}
#: The agents of the README's table; the others answer the two questions.
TABLE_AGENTS = ["SAC", "SACSVG-H3", "InvariantSACSVG-H3"]

#: The metric the decisions read, and the reference of the normalised scores that aggregate over envs.
METRIC_RULE = (
    "Each run is scored twice: its return at 50k (the mean of 10 deterministic episodes), and its area under the "
    "curve, the mean of its evaluations at 25k..50k (the checkpoints after 40% of the run). The decisions read the "
    "area under the curve. Across envs, scores are normalised per env as (score - random) / (SAC - random), with the "
    "random policy's mean return over 100 episodes and SAC's mean score on that env in the same library set. Every "
    "interval is rliable's stratified-bootstrap 95% percentile interval (50,000 resamples, seeded), over seeds within "
    "each env; the probability of improvement P(X > Y) is rliable's (per env the Mann-Whitney statistic, averaged "
    "over envs)."
)
LEAD_RULE = (
    "InvariantSACSVG-H3's lead over SACSVG-H3 is real when P(InvariantSACSVG-H3 > SACSVG-H3), over the three envs, has "
    "its 95% interval wholly above 0.5. If it is real, it comes from the invariance term when P(InvariantSACSVG-H3 > "
    "InvariantSACSVG-H3-w0) is wholly above 0.5; from the second model and the invariant trainer's other parts when "
    "that interval is not, and P(InvariantSACSVG-H3-w0 > SACSVG-H3) is wholly above 0.5; otherwise 10 seeds cannot "
    "say which. If it is not real, the answer is that there is no lead at 10 seeds."
)
TRUST_RULE = (
    "expansion_trust: with P = P(SACSVG-H3 > SACSVG-H3-no-trust) over the three envs, in_range stays the presets' "
    "default when P's 95% interval is wholly above 0.5. Otherwise (wholly below, or containing 0.5) the default "
    "becomes None, SAC-SVG's literal expansion: in_range was chosen on 3 seeds, costs 1.14x per step, and an option "
    "stays a default only on evidence that it wins."
)
#: Issue 40's learning cells, on the same protocol (run after issue 39's: ``run --agents`` names them). Both are
#: SACSVG-H3-small with a factored world model: the causal trainer at its defaults (the discovery rule and its retests
#: as the commit the runs are made with sets them), and every edge (``"factored"``).
CAUSAL_AGENTS = {
    "SACSVG-H3-causal": "SACSVG-H3-in_range-causal-small",
    "SACSVG-H3-factored": "SACSVG-H3-in_range-factored-small",
}
CAUSAL_ENVS = ["HalfCheetah-v4", "Hopper-v4"]
CAUSAL_RULE = (
    "Issue 40's learning target: on each of HalfCheetah-v4 and Hopper-v4, the IQM of the area under the curve of "
    "SACSVG-H3-causal is at least SACSVG-H3's (the MLE model), from one library set with 10 seeds each; the same is "
    "reported for SACSVG-H3-factored. SACSVG-H3's records are issue 39's, a valid baseline for runs made at a later "
    "commit while python -m benchmarks.mle_checksum prints the same digests at both commits. If SACSVG-H3-causal "
    "meets the target on both envs, the causal model becomes InvariantSACSVG's default trainer only when "
    "P(SACSVG-H3-causal > InvariantSACSVG-H3) over the two envs has its 95% interval wholly above 0.5; otherwise "
    "InvariantSACSVG keeps the paper's invariant trainer. The causal runs start only after the parent-test "
    "calibration has decided the causal trainer's default rule, and run on that default (the third round chose a "
    "constant floor; the fourth chose a floor falling with the data, the default once it is measured again)."
)
RULES = {"metric": METRIC_RULE, "lead": LEAD_RULE, "trust": TRUST_RULE, "causal": CAUSAL_RULE}
#: Every label the runs can train: issue 39's and issue 40's.
ALL_AGENTS = {**AGENTS, **CAUSAL_AGENTS}


def run_path(label: str, env_id: str, seed: int) -> Path:
    return RUNS / f"{label}__{env_id}__{seed}.json"


def random_path(env_id: str) -> Path:
    return RANDOM_RUNS / f"{env_id}.json"
