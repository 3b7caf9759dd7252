"""The operator console: a viser browser app (3D view, gizmos, panels) and the operator state behind it."""
