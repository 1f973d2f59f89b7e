"""The reproduction of the seed paper's examples, claims and gains table."""
