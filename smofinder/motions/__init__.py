"""A motion file as the layers above see it, whatever its format: read (load) with its joint positions, and exported."""
