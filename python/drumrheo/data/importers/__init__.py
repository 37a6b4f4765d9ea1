"""Importers of other codes' output into a drumrheo dataset (`drumrheo import FORMAT SRC DIR`):
`lammps` (text dumps, `dump` the streaming reader) and, through `drumrheo.data.writer`, the rest.
"""
