"""liswarm.report"""
