"""Layer 2, files: images to grey levels (``grey``), frame sources (``frames``), the HDF5 results
file (``results_file``) with one-line HDF5 errors (``hdf5``), and exports to CSV and VTK (``export``)."""
