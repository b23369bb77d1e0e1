"""Blunt dissection (Elek, Nagy et al. 2017): the dissection-profile perception, next the subtask."""
