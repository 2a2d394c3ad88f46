"""Adapters: files, PointCloud2 messages, bags and YAML in and out of the core's numpy arrays."""
