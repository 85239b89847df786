"""JSON Schemas of every skillcell file and message, shipped as package data."""
