"""The stored index: HDF5 shards of landmarks, each with its M-tree, and the manifest that names them."""
