"""Peers: other libraries' implementations trained at dpsac's settings into dpsac run directories.

A peer run is a run directory like any other (``config.json`` says who trained it, in ``config.impl``): it writes
through the same ``dpsac.runs.Recorder`` as dpsac's own trainer (eval.csv, progress.csv, TensorBoard events,
status.json, the checkpoint and the final policy), so that ``dpsac report``, ``dpsac eval`` and a sweep read it
as they read ours.

- ``sb3``: Stable-Baselines3's SAC and TD3 (``--impl sb3``), the parity check of dpsac's agents.
"""
