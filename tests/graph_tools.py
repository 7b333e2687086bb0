"""Reads topomap's graph exports with networkx, as a user's graph tools would, and prints what it found as JSON.

Usage: python tests/graph_tools.py MAP.graphml MAP.node-link.json
Run by tests/export.rs with the Python of .ci/venv (networkx pinned there by .ci/run).
"""
import json
import sys

import networkx as nx


def summary(g):
    return {
        "directed": g.is_directed(),
        "nodes": sorted(g.nodes),
        "edges": sorted(sorted(e) for e in g.edges),
        "attributes": {str(n): g.nodes[n] for n in sorted(g.nodes)},
        "lengths": {f"{a}-{b}": g.edges[a, b]["length"] for a, b in sorted(sorted(e) for e in g.edges)},
    }


graphml = nx.read_graphml(sys.argv[1], node_type=int)
with open(sys.argv[2]) as f:
    node_link = nx.node_link_graph(json.load(f), edges="edges")
print(json.dumps({"version": nx.__version__, "graphml": summary(graphml), "node_link": summary(node_link)}))
