"""The task as Gymnasium environments: one arm (WallPushEnv) and a compiled vector of arms."""
