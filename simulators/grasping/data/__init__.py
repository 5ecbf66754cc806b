"""Training data: simulate (:mod:`.generate`) -> store (:mod:`.shards`) -> load
(:mod:`.dataset`)."""
