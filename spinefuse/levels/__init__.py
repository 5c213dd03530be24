"""The level vocabulary: lumbar levels, methods, the per-sample class scheme (`scheme`) and runs of equal
class with the MS-TCN segment metrics (`segments`)."""
