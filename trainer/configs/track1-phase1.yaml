# Track 1, phase 1 (the seed's appendix, table "PPO training hyperparameters"): the SimpleCNN
# backbone with observation normalisation, 1.4M decisions. forage_obs_norm and the
# forage_pixel_noise keys are what the README's runs added to the seed's settings.
#   forage-train --config trainer/configs/track1-phase1.yaml --condition normal,fog --out runs/phase1
# An ML-Agents trainer config; `forage_model` is forage's own key (ML-Agents has no GLU model).
behaviors:
  Mouse:
    trainer_type: ppo
    hyperparameters:
      batch_size: 128
      buffer_size: 4096
      learning_rate: 9.0e-5
      learning_rate_schedule: linear
      beta: 0.005
      epsilon: 0.2
      lambd: 0.95
      num_epoch: 6                # six passes per buffer (the seed's 3; README: "six epochs, capped")
      forage_pixel_noise: 16      # training frames get Gaussian noise, σ uniform in [0, 16] grey levels (README: seeds 1-3)
      forage_pixel_noise_share: 0.5   # ...on half of them, the rest as rendered (README: seeds 1-3, (a) 0.606 -> 0.882)
      forage_minibatch_shards: 2      # each minibatch's gradient in two halves side by side: ~20% more decisions/s on 2 cores
    network_settings:
      normalize: true
      hidden_units: 256
      num_layers: 1
      vis_encode_type: simple
      forage_model: simple-norm
      forage_obs_norm: local      # each pixel by its 9×9 neighbourhood's mean and deviation (the seed's: running)
    reward_signals:
      extrinsic:
        gamma: 0.99
        strength: 1.0
    max_steps: 1400000
    time_horizon: 64
    checkpoint_interval: 20000
    keep_checkpoints: 0
