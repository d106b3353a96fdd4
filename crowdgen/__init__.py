"""crowdgen: 3D faces and crowds driven by personality impressions."""
__version__ = "0.1.0"
