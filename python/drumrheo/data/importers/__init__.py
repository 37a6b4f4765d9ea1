"""Importers of other codes' output into a drumrheo dataset (`drumrheo import FORMAT SRC DIR`):
`lammps` (text dumps, `dump` the streaming reader), `table` (CSV or NumPy files from any code),
`moment` the contact moment both rebuild from contact forces; `drumrheo.data.writer` for the rest.
"""
