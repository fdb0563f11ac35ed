"""File I/O at the edges: meshes, images, glTF, reports. Everything is written atomically."""
