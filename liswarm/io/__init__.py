"""liswarm.io"""
