"""liswarm.eval"""
