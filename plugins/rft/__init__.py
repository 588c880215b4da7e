"""Resistive Force Theory drag on the threads."""
