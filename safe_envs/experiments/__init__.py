"""Reproductions of the thesis's numerical experiments, as importable runner functions.

The scripts in ``scripts/`` parse arguments, spread cases over processes and print tables;
the science lives here so that other front ends (a CLI, a distributed sweep) reuse it.
"""
