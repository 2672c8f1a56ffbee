"""Data in and out: inD/rounD (levelX) recordings, lanelet maps, the task filter and slices, Parquet
tables written atomically, and the scheduled refresh of the raw data."""
