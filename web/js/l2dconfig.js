// The training hyperparameters the form offers, with the defaults of L2DConfig (worker/l2d/config.py), which
// the form shows as placeholders. Only the fields a user changes are sent: the server fills in the rest from
// L2DConfig itself and checks every value, so a stale default here can mislead a placeholder but never a job.

export const DEFAULT_OBS_KEYS = ['robot0_eef_pos', 'robot0_eef_quat', 'robot0_gripper_qpos', 'object'];

export const NUMBER_FIELDS = [
  { name: 'seed', label: 'Seed', default: 0, step: 1, min: 0, help: 'the same seed and labels give the same model' },
  { name: 'contrastive_steps', label: 'Contrastive steps', default: 500, step: 1, min: 0, help: 'triplet-loss training of the encoder (S1, S2)' },
  { name: 'critic_steps', label: 'Critic steps', default: 1000, step: 1, min: 1, help: 'Bradley-Terry training of the quality critic' },
  { name: 'num_segments', label: 'Segments in the pool', default: 20000, step: 1, min: 1, help: 'segments training batches are drawn from' },
  { name: 'segment_length', label: 'Segment length', default: 48, step: 1, min: 1, help: 'frames per segment' },
  { name: 'batch_size', label: 'Batch size', default: 128, step: 1, min: 1 },
  { name: 'learning_rate', label: 'Critic learning rate', default: 1e-4, step: 'any', min: 0 },
  { name: 'min_demos_per_level', label: 'Minimum demos per level', default: 2, step: 1, min: 1, help: 'fewer labels in a level refuse the job' },
];

export const BOOLEAN_FIELDS = [
  { name: 'use_velocities', label: 'velocity channels', default: true },
  { name: 'use_accelerations', label: 'acceleration channels', default: true },
  { name: 'use_actions', label: 'actions as features', default: false },
];

export const DEVICES = ['auto', 'cpu', 'cuda'];
export const METHODS = [
  { value: 'l2d', label: 'L2D (Learning to Discern)' },
  { value: 'preference', label: 'Preference baseline (critic only)' },
];
