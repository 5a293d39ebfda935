"""The live demo: node processes, DDS collection, scoring against ground truth, outputs."""
