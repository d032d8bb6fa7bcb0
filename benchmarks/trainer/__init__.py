"""Parts of the trainer benchmark (``metapg bench trainer``): ``batched`` measures K candidate
losses x S seeds in one lockstep (``--batched-k``)."""
