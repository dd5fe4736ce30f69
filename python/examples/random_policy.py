"""Our PushT as a Gymnasium environment, driven by a random policy; writes the last frame.

    python python/examples/random_policy.py [--episodes 3] [--frame frame.png]
"""

import argparse

import gymnasium as gym
import numpy as np

import pachs.draw
import pachs.gym  # noqa: F401  (registers pachs/PushT-v0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--variant", default="fixed")
    ap.add_argument("--frame", default="frame.png")
    a = ap.parse_args()
    env = gym.make("pachs/PushT-v0", variant=a.variant, render_mode="rgb_array")
    for ep in range(a.episodes):
        obs, info = env.reset(seed=ep)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            total, steps, done = total + reward, steps + 1, terminated or truncated
        print(f"episode {ep}: {steps} steps, return {total:.3f}, "
              f"{'goal' if terminated and info['valid'] else 'refused edge' if not info['valid'] else 'truncated'}, "
              f"distance to goal {info['distance_to_goal']:.3f}")
    frame = env.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8
    print("wrote", pachs.draw.write_png(frame, a.frame))


if __name__ == "__main__":
    main()
