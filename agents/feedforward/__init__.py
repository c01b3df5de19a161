"""Feedforward iterative learning control: a correction of the reference learnt across repetitions.

Weight tuners change how the NMPC weighs tracking against effort; the error a drifting plant leaves
behind (friction, a softer servo, a heavier nozzle, the thread's pull) repeats part after part, and this
family learns it away instead: before each repetition the reference the NMPC tracks is corrected by the
errors of the last ones. It sits beside any weight tuner.

* :mod:`.law`: the P-type update with a phase lead and a zero-phase Q-filter, as pure functions;
* :mod:`.config`: :class:`FeedforwardConfig`, the law's and the safeguard's parameters;
* :mod:`.learner`: :class:`FeedforwardLearner`, the correction across repetitions and its safeguard (back off
  when the error norm grows, fall back to no correction when it keeps growing);
* :mod:`.tuner`: :class:`FeedforwardTuner`, any :class:`~agents.base.Tuner` with the learner beside it.
"""

from agents.feedforward.config import FeedforwardConfig
from agents.feedforward.law import FILTERS, lead_shift, moving_average, p_type_update, q_filter
from agents.feedforward.learner import FeedforwardLearner
from agents.feedforward.tuner import FeedforwardTuner

__all__ = ["FILTERS", "FeedforwardConfig", "FeedforwardLearner", "FeedforwardTuner", "lead_shift",
           "moving_average", "p_type_update", "q_filter"]
