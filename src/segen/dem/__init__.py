"""Discrete-element ground truth: LAMMPS dumps, coarse-graining, closures, comparison."""
