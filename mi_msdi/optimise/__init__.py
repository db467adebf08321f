"""MSDI constrained motion optimisation: see the optimisation issue; not implemented yet."""
