"""Conditional diffusion models of p(x* | y) (Li et al., Sec. 3.2-3.3), in pieces with one job each.

* :mod:`.settings`: the pydantic settings of a network, a schedule, a training run, the hybrid
  loss and sampling;
* :mod:`.normaliser`: min-max scaling of x and y from dataset statistics;
* :mod:`.networks`: the noise predictors eps_theta(x_k, k, y) (MLP U-Net and 1-D conv U-Net);
* :mod:`.schedule`: the noise schedule and reverse steps (diffusers' schedulers), eqs. (3), (6);
* :mod:`.guidance`: classifier-free guidance and its rescale;
* :mod:`.sampling`: the batched reverse process;
* :mod:`.losses`: L_diff (eq. 4), the one-step reverse sample, L_vio and the hybrid loss
  (eqs. 7 and 9);
* :mod:`.mu_gt`: mu_GT (eq. 8), precomputed per training row over a grid of k;
* :mod:`.objectives`: the training losses as objects a generator class chooses (L_diff, the
  hybrid loss with its V and mu_GT table), so a new loss leaves the training loop alone;
* :mod:`.loop`: the training loop's stateless pieces (seeded streams, split, lr and EMA);
* :mod:`.training`: the training loop (Adam, EMA, clipping, validation, resume);
* :mod:`.run_folder`: a run directory's checkpoints, what resume needs and may continue;
* :mod:`.checkpoint`: safetensors weights plus a JSON metadata file; nothing is unpickled;
* :mod:`.model`: a trained network with its normaliser and schedule, ready to sample.

Nothing here is imported by ``bench list``: torch and diffusers load when a model is used.
"""
