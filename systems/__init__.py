"""Drake LeafSystems: thin shells that own ports, state and events and call the algorithms."""
