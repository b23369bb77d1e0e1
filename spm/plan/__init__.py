"""Planning: a loaded workflow validated into a plan, every motion checked against the arms' limits."""
