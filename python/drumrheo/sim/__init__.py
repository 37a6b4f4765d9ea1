"""Running the engine: `engine` (one drum stepped from Python), `runner` (one run of the protocol
into a dataset), `identity` (which configs share a dataset directory), `ensemble` (every run of a
campaign on Dask, with `cluster` and `progress`), `campaign` (`reproduce`: simulate, then analyze).

Nothing here is imported by the analysis; the analysis reads the dataset only (`drumrheo.data`).
"""
