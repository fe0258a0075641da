"""File formats that need more than numpy: domain files with meshes (meshio), VTK export."""
