"""Importers of other codes' output into a drumrheo dataset (`drumrheo import FORMAT SRC DIR`):
`lammps` (text dumps, `dump` the streaming reader) and `table` (CSV or NumPy files from any code,
read by `rows` and `npz`); `moment` the contact moment both rebuild from contact forces;
`drumrheo.data.writer` for the rest.
"""
