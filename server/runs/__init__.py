"""Runs: the manager (``manager``: queue, worker processes, store rows), the worker process
(``worker``: the stepping loop, controls, checkpoints), the interface every kind implements
(``base.LabRun``), the registry of kinds (``kinds.KINDS``) and one module per kind
(``walk``: walk and explore, ``options``, ``navigate``, ``experiment``).

This package imports nothing of ``soda_lab.api`` or ``soda_lab.scene`` except the snapshot
channel the worker writes to (``soda_lab.scene.channel``).
"""
