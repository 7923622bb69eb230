"""scenario: the run description, parsed once, which design, netem, agentd and the launcher read.

One layer above :mod:`mascore` and below everything that uses a run
description.  It holds the records (:mod:`scenario.records`, the delay profiles
of :mod:`scenario.profiles`, the links of :mod:`scenario.links`, the faults of
:mod:`scenario.faults`), their strict parsing (:mod:`scenario.parse`), the
format's schema (:mod:`scenario.schema`, from which the shipped JSON Schema and
the field reference of docs/scenario.md are generated) and the one supported
way to derive a scenario from another (:func:`replace`, by field path).

>>> import scenario
>>> scn = scenario.load_scenario("deploy/scenarios/paper_a.toml")     # doctest: +SKIP
>>> faster = scenario.replace(scn, "links[kind=act].profile.offset", 2.3)  # doctest: +SKIP
"""

from mascore.errors import ScenarioError
from scenario.derive import replace
from scenario.parse import (FORMAT, MODES, SOLVERS, VERSION, load_scenario, parse_scenario,
                            spanning_tree_unreached)
from scenario.records import (RESTART_POLICIES, DesignParams, Disturbance, Edge, Follower,
                              Leader, ObserverParams, RuntimeParams, Scenario, Supervision)

__all__ = ["load_scenario", "parse_scenario", "replace", "spanning_tree_unreached", "ScenarioError",
           "FORMAT", "VERSION", "MODES", "SOLVERS", "RESTART_POLICIES", "Disturbance", "Leader",
           "Follower", "Edge", "DesignParams", "ObserverParams", "RuntimeParams", "Supervision",
           "Scenario"]
