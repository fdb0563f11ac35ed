"""Map bakers, one module per map family; each is a function on arrays (see baker.bakes.normal)."""
