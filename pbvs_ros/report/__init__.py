"""`pbvs report`: the paper's figures, their series as CSV and a summary, from any bag of the graph.

series.py reads a bag into plain arrays, decay.py fits the decay of |e|, summary.py computes the
run's numbers (the outcome exactly as `pbvs launch` does), figures.py draws each figure with the
series it plots, page.py writes the self-contained index.html, build.py writes it all into a folder.
"""
