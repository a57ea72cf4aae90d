"""The abstraction module: learned dense descriptors (paper Sec. III)."""
