# MJX: the whole batch in one jitted program; the fast path on a GPU.
name: mjx
