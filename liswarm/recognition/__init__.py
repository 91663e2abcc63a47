"""liswarm.recognition"""
