"""context — evidence that does not come from a sensor classifier.

Task progress (the paper's linear context mass), the temporal recursion of the
previous fused belief, and surgical-workflow knowledge as a networkx graph.
"""
