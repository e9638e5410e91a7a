"""What the stored runs mean: ratings against the paper's scheme, run selection, weighted scores, recomputed
metrics, exports."""
