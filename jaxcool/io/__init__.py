"""File output and plotting: kept out of the numerical core."""
