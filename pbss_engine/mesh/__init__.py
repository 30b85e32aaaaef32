"""Objects: loading and repair, physical properties, convex decomposition."""
