# The reward source and every source's options (torchrl_d2r.rl.reward_sources.make_reward_env); reward.source picks one.
source: gt              # gt | vlm | premature | strict
mode: episode_end       # episode_end (the paper's RL) | per_step (its Fig. 2 example: a reward every step)
fp_rate: 1.0            # premature: P(fire) on a failed episode that grasped
progress_key: grasp_success  # premature: the MetaWorld info flag of a "progress" failure (coffee-push: near_object)
progress_below: null     # premature: read progress_key as a distance, progress = value < this (drawer-open: obj_to_target 0.1)
fn_rate: 0.31           # strict: P(miss) on a success
critic: null            # vlm: model id / folder / server URL
model: vlm-sd           # vlm: a registered reward model (`d2r evaluate --help` lists them; critics.reward_model_names())
demo_index: 0           # vlm (icl, gvl, roboclip): the in-context / target demo
instruction: null       # vlm: the instruction (default: the paper's generic one)
best_json: null         # vlm: an optimize run's best.json
render_on_demand: true  # vlm: render the critic camera only at the 5 frames the episode-end critic reads
answer_rule: official   # vlm: a malformed answer is no success (official) | renormalize (P("1") over the two digits)
label_in: worker        # vlm: who asks the critic at an episode's end: worker (each env; scales with workers) |
                        # trainer (one call per batch: workers never wait and load no model; with multi_async the
                        # trainer's calls run one at a time). Same rewards (docs/performance.md, "RL collection")
options: {}             # vlm: the reward model's own options (threshold; roboclip: s3d_weights, s3d_dict; topreward:
                        # num_frames, binary): +reward.options.NAME=VALUE (torchrl_d2r.rl.reward_sources)
