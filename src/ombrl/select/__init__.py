"""`ombrl select`: choose the model, the agent configuration and the checkpoint offline, without the real
environment, and measure how well each offline estimator would have chosen.

- `estimators`: the offline estimators (`REGISTRY`: each a function of one curve.jsonl line and what a run
  must log for it), pure;
- `candidates`: a dataset's (agent run, evaluation) pairs, with what was scored after training joined in;
- `scoring`: scoring kept actors after training, in other models (`cross_evaluate`) and by FQE
  (`fqe_evaluate`);
- `validation`: every estimator's and static metric's picks against the real returns (`validate`:
  selection.json);
- `ranking`: the rankings and `select`, the command's whole logic, returning a `SelectionResult`;
- `block`: the stable experiment's block report (`ombrl run` writes it), whose offline-selected agents and
  validation are these.

It reads the run folders through the report's run index (`ombrl.report.runs_index`), never its renderers.
"""

from ombrl.select.candidates import Candidate, candidates, fqe_lines, fqe_settings
from ombrl.select.estimators import BASELINES, ESTIMATORS, FALLBACK, NEEDS, REGISTRY, Estimator, finite
from ombrl.select.ranking import (
    MODEL_METRIC,
    DatasetSelection,
    RankedModel,
    SelectionResult,
    rank_checkpoints,
    rank_configurations,
    rank_models,
    select,
)
from ombrl.select.scoring import cross_evaluate, fqe_evaluate
from ombrl.select.validation import (
    Scored,
    configuration_estimate,
    group_configurations,
    normalized_truth,
    random_regret,
    regret_at_1,
    run_names,
    spearman,
    validate,
)

__all__ = ["BASELINES", "Candidate", "DatasetSelection", "ESTIMATORS", "Estimator", "FALLBACK",
           "MODEL_METRIC", "NEEDS", "REGISTRY", "RankedModel", "Scored", "SelectionResult", "candidates",
           "configuration_estimate", "cross_evaluate", "finite", "fqe_evaluate", "fqe_lines",
           "fqe_settings", "group_configurations", "normalized_truth", "random_regret", "rank_checkpoints",
           "rank_configurations", "rank_models", "regret_at_1", "run_names", "select", "spearman",
           "validate"]
