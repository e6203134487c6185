"""Importers of other people's shapes: Sweet Home 3D libraries (`sh3f`, `sh3f_import`), mesh files
(`mesh_import`) with part labelling and its review page, and the authors' data layout (`tmnet_layout`)."""
