"""liswarm.stages"""
