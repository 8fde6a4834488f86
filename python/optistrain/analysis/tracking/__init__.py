"""Lagrangian tracking through long sequences (method.md §6): the :func:`track` entry point
(``sequence``), the per-frame state machine (``tracker``), the base-update policies
(``base_update``) and the grid helpers (``fill``)."""
