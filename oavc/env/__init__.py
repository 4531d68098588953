"""A PettingZoo environment for learned planners inside the safe cells (issue 16).

``parallel_env(scenario="paper_moving_target", **options)`` returns a
:class:`pettingzoo.ParallelEnv` (needs the ``env`` extra: ``pip install oavc[env]``) in which
every pursuer is an agent choosing its waypoint while the cells and the MPC keep it safe; see
:mod:`oavc.env.parallel` and README "Learning inside the safe cells". The observation and the
action-to-waypoint code (:mod:`oavc.env.observation`), the projection into a cell
(:mod:`oavc.env.projection`) and the policy file format (:mod:`oavc.env.policy`) are plain numpy
and import without the extra; the ``learned`` planner uses them.
"""

from __future__ import annotations


def parallel_env(scenario="paper_moving_target", **options):
    """The environment of ``scenario`` (a bundled name, a TOML path or a Scenario).

    See :class:`oavc.env.parallel.OavcParallelEnv` for the options.
    """
    from oavc.env.parallel import OavcParallelEnv

    return OavcParallelEnv(scenario, **options)
