"""liswarm.sim"""
