"""The evaluation layer: missions and seeded sets, the reserved seed blocks, the episode runners and
the score. It imports the policies below it (``agents.rate_tracking``) and ``tether_env``, never the
training engines above it (:mod:`agents.harness`).

* :mod:`agents.evaluation.seeds`: every reserved seed block and the overlap check;
* :mod:`agents.evaluation.missions`: the mission ranges, draws and start widths;
* :mod:`agents.evaluation.scores`: the success-weighted mission time and its named failure costs;
* :mod:`agents.evaluation.rollout`: the episode runners (one env batch, or Gymnasium envs);
* :mod:`agents.evaluation.sets`: the comparison's evaluation sets and the validation set.
"""
