"""The teaching demo's workings, behind the routes of ``soda_lab.api.demo``.

- ``soda_lab.demo.runs``: what a run offers the demo (its frozen GNG, its learned options,
  its saved agent) and the caches of loaded runs, activation fields and policy sessions;
- ``soda_lab.demo.probes``: one scan, one climb, one trajectory-following run from a pose;
- ``soda_lab.demo.policy``: stepping a navigate run's learned policy one action at a time;
- ``soda_lab.demo.words``: every answer's pieces, and the words a class reads.

The maths lives in the library (``soda.learn``); these modules only load, check and explain.
"""
