"""Skill bundles of the scrabble-task2 cell, learned from cells/demos/scrabble-task2.mcap (entry points
``skillcell.skills``: ``scrabble-task2.<skill>``)."""

from skillcell_plugins.skills import bundles_in

__getattr__ = bundles_in(__file__)
