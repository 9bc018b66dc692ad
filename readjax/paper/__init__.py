"""The paper's tables: what each one runs (`runs`), the paper's reported numbers (`values`), and
ours beside them as table.md / table.csv / table.png (`tables`)."""
