"""Paper tools: reproduce the seed paper's figures, tables and claims; the solver benchmark."""
