"""Tools for developing the package itself (not used at run time): the import-graph check."""
