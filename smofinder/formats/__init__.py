"""Files to plain data: the ASF, AMC and BVH readers, and finding the files of a library (imports nothing above it)."""
