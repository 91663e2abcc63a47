"""liswarm.runtime"""
