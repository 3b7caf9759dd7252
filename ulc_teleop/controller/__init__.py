"""Controllers: the ULC command space, command processing, policy runtime and safety."""
