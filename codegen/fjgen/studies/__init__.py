"""Studies: what runs many closed loops and writes a report. ``sweep`` (``fjgen sweep``) and its
figures, ``robustness`` (docs/robustness.md), ``paper`` (docs/paper-reproduction.md) with the
state-bound and offset-free studies it runs, the fault study (docs/faults.md) and the closed-loop QP
instances the solver tests replay. One floor above :mod:`fjgen.sim` (one closed loop)."""
