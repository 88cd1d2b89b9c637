"""
The benchmarks: scripts that measure speed, memory and learning, each run from the repository root as
``python -m benchmarks.<name>`` (``python benchmarks/<name>.py`` works too), and the few modules they share:

- :mod:`benchmarks.agents`: the one registry of agent configurations (``AGENTS``, ``make_agent``) and ``run_one``,
  which trains one agent and evaluates it at checkpoints;
- :mod:`benchmarks.records`: per-run JSON records, written atomically and read through one function (a broken record
  is reported and run again);
- :mod:`benchmarks.claims`: a lock per run, so that two processes given the same command split its runs;
- :mod:`benchmarks.jobs`: the resumable loop that ties the three together.

Statistics over seeds live in the package (:mod:`sb3_invariant_mbrl.summary`), which never imports this one.
"""
