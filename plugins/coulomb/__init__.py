"""Coulomb repulsion between the charges: the force term, near pairs, the direct far field and the tree."""
