"""The simulated robot protocols of the paper: ND-ACC (Table VIII) and CH-Rate (Table IX).

Modules: ``config`` (the ``sim-trials`` settings; imports nothing heavy),
``protocols`` (define and run one trial), ``runner`` (many trials in worker
processes), ``store`` (the streamed JSONL log), ``tables`` (the paper's
tables), ``stats`` (Wilson intervals, the exact McNemar test), ``report``
(runs side by side with both: ``qfaap trials-report``), ``figures`` (Fig.
9/10-like pictures) and ``session`` (one whole run:
``run_sim_trials(SimTrialsConfig(...))``). Nothing is imported here, so
reading the config does not load torch or PyBullet.
"""
