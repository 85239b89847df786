"""The shipped cell configs and their demonstrations, as package data (see skillcell.shipped)."""
