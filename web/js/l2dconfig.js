// The training hyperparameters the form offers, with the words it shows for them. Their defaults and limits
// (type, minimum, maximum) come from the server (GET /api/v1/jobs/hyperparameters, L2DConfig's own), so this
// file never holds a copy that could go stale. Only the fields a user changes are sent; the server fills in the
// rest and checks every value.

export const NUMBER_FIELDS = [
  { name: 'seed', label: 'Seed', help: 'the same seed and labels give the same model' },
  { name: 'contrastive_steps', label: 'Contrastive steps', help: 'triplet-loss training of the encoder (S1, S2)' },
  { name: 'critic_steps', label: 'Critic steps', help: 'Bradley-Terry training of the quality critic' },
  { name: 'num_segments', label: 'Segments in the pool', help: 'segments training batches are drawn from' },
  { name: 'segment_length', label: 'Segment length', help: 'frames per segment' },
  { name: 'batch_size', label: 'Batch size' },
  { name: 'learning_rate', label: 'Critic learning rate' },
  { name: 'tremor_pairs', label: 'Tremor pairs', help: 'per labelled pair in a critic batch, a segment ranked above its copy with a hand tremor added; 0 turns them off' },
  { name: 'ensemble_size', label: 'Ensemble size', help: 'models trained from different seeds, their scores averaged for a steadier ranking; they train side by side on the CPU cores' },
  { name: 'cue_significance', label: 'Cue significance', help: 'task cues count only if labels shuffled at random fit them as well at most this often; 1, the default, always counts them' },
  { name: 'propagation', label: 'Style propagation', help: 'how far scores spread between ranked demos that move alike (most likely one person\'s); below 1, 0 scores each demo alone' },
  { name: 'propagation_steps', label: 'Propagation steps', help: 'how many times each ranked demo takes the mean of its style neighbours\' scores; 0 spreads them to the fixed point the style propagation sets' },
  { name: 'neighbours', label: 'Style neighbours', help: 'the demos closest in style that each demo\'s score spreads to' },
  { name: 'min_demos_per_level', label: 'Minimum demos per level', help: 'fewer labels in a level refuse the job' },
];

export const BOOLEAN_FIELDS = [
  { name: 'use_velocities', label: 'velocity channels' },
  { name: 'use_accelerations', label: 'acceleration channels' },
  { name: 'use_actions', label: 'actions as features' },
  { name: 'train_encoder_with_critic', label: 'fine-tune the encoder with the critic' },
  { name: 'task_cues', label: 'task cues (backtracking, regrasps, stops), weighted by your labels' },
  { name: 'critic_gate', label: 'the critic judges only people like the labelled ones (with task cues)' },
  { name: 'anchor_labels', label: 'labelled demos join the style propagation, held at their labels' },
];

// Fields with a fixed set of values; the values themselves come from the server's limits (`choices`).
export const CHOICE_FIELDS = [
  { name: 'cue_view', label: 'Task cues read as', help: 'events: counts of regrasps and lifts as measured, the rest against the same person\'s better demos; shortfall: every cue against them; level: as measured; spread: as measured and their spread over the person\'s demos; both: as measured and against the best, weighed together; validated: the view that ranks a held-out labelled level best; blend: level and shortfall averaged' },
  { name: 'device', label: 'Device' },
];
export const METHOD_NAMES = {
  l2d: 'L2D (Learning to Discern)',
  preference: 'Preference baseline (critic only)',
  sparc: 'SPARC smoothness (no labels needed)',
  jerk: 'Mean jerk (no labels needed)',
  psd: 'High-frequency power (no labels needed)',
  length: 'Episode length (no labels needed)',
  action_variance: 'Action variance (no labels needed)',
};
