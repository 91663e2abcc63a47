"""liswarm.tracking"""
