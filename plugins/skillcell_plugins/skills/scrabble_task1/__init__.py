"""Skill bundles of the scrabble-task1 cell, learned from cells/demos/scrabble-task1.mcap (entry points
``skillcell.skills``: ``scrabble-task1.<skill>``)."""

from skillcell_plugins.skills import bundles_in

__getattr__ = bundles_in(__file__)
