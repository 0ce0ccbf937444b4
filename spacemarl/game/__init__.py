"""Collision-avoidance game of thesis chapter 5.

Modules: ``pc`` (Foster 2-D Pc, CLI), ``cdm`` (CCSDS CDM reader), ``gravity``,
``atmosphere``, ``orbit`` (Cowell propagator), ``radar`` (Haystack), ``ekf``,
``nash`` (bimatrix equilibria), ``oneshot``, ``repeated``, ``conjunction`` (EKF-driven
per-round Pc) and ``experiments`` (tables 5.3, 5.6, 5.8 and figure 5.1).
"""
