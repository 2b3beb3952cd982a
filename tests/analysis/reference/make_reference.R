#!/usr/bin/env Rscript
# Reference results of `softnash analyze` computed with R (lme4, lmerTest, afex).
#
# For each trial CSV in tests/analysis/data (reference_trials.csv, sim12_trials.csv) this
# writes tests/analysis/reference/<name>.json (every number the Python tests compare) and
# tests/analysis/reference/<name>_contrasts.csv (the mixed-model contrasts, for reading).
# The tests do not need R; run this where R is installed to regenerate them:
#
#   Rscript tests/analysis/reference/make_reference.R
#
# The analysis rules are those of docs/metrics.md, restated here independently:
# * metrics rms_mm, conflict_J, nfi, balanced_score, soas, tlx; rows with a missing
#   value of the metric are dropped;
# * structural values: conflict_J and nfi of NONE (no assistive force) are left out
#   of the inferential tests;
# * a metric whose range is within 1e-9 of its largest magnitude is constant: no tests;
# * cell mean = a participant's mean over their trials of a mode;
# * RM-ANOVA (afex::aov_ez) on the cell means of the participants with every mode,
#   with Mauchly's test (afex and stats::mauchly.test) and the GG and HF corrections;
# * lmer(y ~ mode + (1 | participant), REML) on the trials, mode treatment-coded with
#   CLASSIC as reference; lmerTest's Satterthwaite df, t and p; Wald z p = 2 pnorm(-|t|);
#   Holm across the contrasts of a metric for both;
# * paired t tests of each mode's cell means against CLASSIC (participants with both),
#   Holm across the modes, dz = mean(d) / sd(d).
suppressPackageStartupMessages({
  library(lme4); library(lmerTest); library(afex); library(jsonlite)
})

args <- commandArgs(trailingOnly = FALSE)
script <- sub("^--file=", "", args[grep("^--file=", args)])
here <- if (length(script)) dirname(normalizePath(script)) else "tests/analysis/reference"
data_dir <- file.path(dirname(here), "data")

MODE_ORDER <- c("CLASSIC", "NASH_0", "NASH_1", "NASH_2", "NASH_3", "NASH_5", "NASH_8", "NONE")
METRICS <- c("rms_mm", "conflict_J", "nfi", "balanced_score", "soas", "tlx")
STRUCTURAL <- list(conflict_J = "NONE", nfi = "NONE")
REF <- "CLASSIC"

is_constant <- function(y) {
  span <- diff(range(y))
  span <= 1e-9 * max(abs(y))
}

mixed_ref <- function(d, modes) {
  d$mode <- factor(d$mode, levels = modes)
  d$participant <- factor(d$participant)
  fit <- lmerTest::lmer(y ~ mode + (1 | participant), data = d, REML = TRUE)
  co <- summary(fit, ddf = "Satterthwaite")$coefficients
  vc <- as.data.frame(VarCorr(fit))
  rows <- rownames(co)[-1]
  p_z <- 2 * pnorm(-abs(co[rows, "t value"]))
  contr <- data.frame(mode = sub("^mode", "", rows), coef = co[rows, "Estimate"], se = co[rows, "Std. Error"],
                      df_satterthwaite = co[rows, "df"], t = co[rows, "t value"],
                      p_satterthwaite = co[rows, "Pr(>|t|)"], p = p_z, row.names = NULL)
  contr$p_holm <- p.adjust(contr$p, "holm")
  contr$p_satterthwaite_holm <- p.adjust(contr$p_satterthwaite, "holm")
  list(n_obs = nrow(d), n_participants = nlevels(d$participant), intercept = unname(fixef(fit)[1]),
       participant_variance = vc$vcov[vc$grp == "participant"], residual_variance = vc$vcov[vc$grp == "Residual"],
       reml_loglik = as.numeric(logLik(fit, REML = TRUE)), singular = isSingular(fit), contrasts = contr)
}

anova_ref <- function(cells, modes) {
  long <- data.frame(participant = rep(rownames(cells), times = length(modes)),
                     mode = factor(rep(modes, each = nrow(cells)), levels = modes), y = as.vector(cells))
  a <- suppressMessages(afex::aov_ez(id = "participant", dv = "y", data = long, within = "mode",
                                     anova_table = list(correction = "none", es = "none")))
  tab <- a$anova_table
  s <- summary(a)
  out <- list(n_participants = nrow(cells), F = tab$F[1], df_num = tab$`num Df`[1], df_den = tab$`den Df`[1],
              p = tab$`Pr(>F)`[1], ss_mode = s$univariate.tests["mode", "Sum Sq"],
              ss_error = s$univariate.tests["mode", "Error SS"])
  if (!is.null(s$sphericity.tests) && nrow(s$sphericity.tests)) {
    out$mauchly_W <- s$sphericity.tests["mode", "Test statistic"]
    out$mauchly_p <- s$sphericity.tests["mode", "p-value"]
    pa <- s$pval.adjustments
    out$eps_gg <- pa["mode", "GG eps"]; out$p_gg <- pa["mode", "Pr(>F[GG])"]
    out$eps_hf <- pa["mode", "HF eps"]; out$p_hf <- pa["mode", "Pr(>F[HF])"]
    # the same test with stats::mauchly.test (which car and afex follow)
    mt <- stats::mauchly.test(lm(cells ~ 1), X = ~1)
    out$mauchly_W_stats <- unname(mt$statistic); out$mauchly_p_stats <- mt$p.value
  }
  out
}

paired_ref <- function(cells, modes) {
  res <- lapply(setdiff(modes, REF), function(m) {
    ok <- is.finite(cells[, m]) & is.finite(cells[, REF])
    d <- cells[ok, m] - cells[ok, REF]
    tt <- t.test(cells[ok, m], cells[ok, REF], paired = TRUE)
    data.frame(mode = m, n = sum(ok), mean_diff = mean(d), t = unname(tt$statistic), df = unname(tt$parameter),
               p = tt$p.value, dz = mean(d) / sd(d))
  })
  res <- do.call(rbind, res)
  res$p_holm <- p.adjust(res$p, "holm")
  res
}

metric_ref <- function(trials, metric) {
  d <- trials[is.finite(trials[[metric]]), c("participant", "mode", metric)]
  names(d)[3] <- "y"
  if (!nrow(d)) return(list(skipped = TRUE))
  tested <- setdiff(intersect(MODE_ORDER, unique(d$mode)), STRUCTURAL[[metric]])
  d <- d[d$mode %in% tested, ]
  if (is_constant(d$y)) return(list(constant = TRUE, modes = tested))
  cm <- tapply(d$y, list(d$participant, factor(d$mode, levels = tested)), mean)
  complete <- cm[stats::complete.cases(cm), , drop = FALSE]
  list(constant = FALSE, modes = tested,
       excluded_participants = setdiff(rownames(cm), rownames(complete)),
       mixed = mixed_ref(d, tested), anova = anova_ref(complete, tested), paired = paired_ref(cm, tested))
}

for (name in c("reference_trials", "sim12_trials")) {
  trials <- read.csv(file.path(data_dir, paste0(name, ".csv")), stringsAsFactors = FALSE)
  res <- list()
  for (metric in METRICS) if (metric %in% names(trials)) res[[metric]] <- metric_ref(trials, metric)
  doc <- list(source = paste0("tests/analysis/data/", name, ".csv"),
              generated_by = sprintf("R %s, lme4 %s, lmerTest %s, afex %s", getRversion(), packageVersion("lme4"),
                                     packageVersion("lmerTest"), packageVersion("afex")),
              reference = REF, metrics = res)
  writeLines(toJSON(doc, auto_unbox = TRUE, digits = NA, pretty = TRUE, dataframe = "rows"),
             file.path(here, paste0(name, ".json")))
  tabs <- lapply(names(res), function(m) if (!is.null(res[[m]]$mixed)) cbind(metric = m, res[[m]]$mixed$contrasts))
  write.csv(do.call(rbind, tabs), file.path(here, paste0(name, "_contrasts.csv")), row.names = FALSE)
  cat("wrote", file.path(here, paste0(name, ".json")), "\n")
}
